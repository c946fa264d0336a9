# Stochastic level only (Fig. 4b ablation): eq. 9 with the base level fixed at 0.
kind: stochastic_qmc
max_level: ${env.max_level}
beta: ${env.beta}
return_reference: ${oc.select:env.return_reference,0.0}  # R_ref: eq. 11 on R - R_ref; 0 (the paper) unless the env sets one
base_level: 0
scramble: owen
level_decay: 1.0
