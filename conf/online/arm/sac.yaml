# @package _global_
# Figure 2's SAC arm: the SAC family with TorchRL's SACLoss actor term (algo=sac estimator=sac).
# An arm is one (algo, estimator) pair; experiment=fig2 sweeps arm=sac,atq,td3,ddpg,ppo,rpo.
defaults:
  - override /algo: sac
  - override /estimator: sac
