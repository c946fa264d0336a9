# @package _global_
# SAC (Haarnoja et al. 2018) through ATQSACLoss: the online recipe's own defaults (TorchRL's SAC recipe:
# two critics with target networks, lr 3e-4, batch 256); estimator=sac is exactly TorchRL's SACLoss.
loss:
  name: sac
