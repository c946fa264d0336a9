# @package _global_
# CrossQ (Bhatt et al., ICLR 2024) through ATQCrossQLoss: TorchRL's CrossQLoss with the estimator group's
# actor term (estimator=sac is exactly CrossQLoss). The paper's settings (also sb3-contrib's CrossQ
# defaults): no target networks, two critics with BatchRenorm (momentum 0.01) after each hidden layer,
# critics 2 x 2048 and actor 2 x 256, lr 1e-3 with Adam betas (0.5, 0.999), the actor and alpha updated on
# every 3rd critic update, batch 256, one update per frame. Deviations: no BatchRenorm on the critic's
# input (the paper normalizes it too); BatchRenorm's warm-up is TorchRL's default (10k steps; the paper
# 100k); a CPU preset overrides loss.critic_num_cells and network.* (say so in its comments).
loss:
  name: crossq
  critic_num_cells: 2048
  batch_renorm_momentum: 0.01
  policy_delay: 3
network:
  num_cells: 256
  num_qvalue_nets: 2
optim:
  lr: 1.0e-3
  adam_betas: [0.5, 0.999]
  batch_size: 256
