# @package _global_
# Behaviour cloning through TorchRL's BCLoss: the actor's negative log-likelihood of the dataset
# actions (the TanhNormal actor of every other algorithm). CORL's any_percent_bc.py regresses a
# deterministic actor with MSE (lr 3e-4, batch 256) instead; the NLL keeps one actor for all arms.
defaults:
  - override /estimator: sac
algo:
  name: bc
optim:
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4         # unused (no critics)
  alpha_lr: 3.0e-4          # unused
