# @package _global_
# TD3+BC (Fujimoto & Gu 2021) through TorchRL's TD3BCLoss: twin critics with target-policy smoothing, a
# deterministic tanh actor and its targets updated every second update, actor loss -lambda Q + BC with
# lambda = alpha / mean|Q|. Settings: the paper's and CORL's (alpha 2.5, policy noise 0.2, noise clip 0.5,
# lr 3e-4, tau 0.005, batch 256). Deviations: no state normalization (as TorchRL's sota-implementations/
# td3_bc; the paper and CORL normalize), and the recipe's network sizes and budget. No estimator: its
# actor is deterministic.
defaults:
  - override /estimator: sac
algo:
  name: td3_bc
  alpha: 2.5
  policy_noise: 0.2
  noise_clip: 0.5
optim:
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4
