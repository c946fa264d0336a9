# SAC: one independent reparameterized sample per state; exactly torchrl.objectives.SACLoss.
kind: sac
max_level: ${env.max_level}
beta: ${env.beta}
return_reference: ${oc.select:env.return_reference,0.0}  # unused
base_level: 0      # unused
scramble: owen     # unused
level_decay: 1.0   # unused
