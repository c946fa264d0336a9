# @package _global_
# Figure 2's ATQ arm: the paper's ATQ-SAC (algo=sac estimator=atq).
# An arm is one (algo, estimator) pair; experiment=fig2 sweeps arm=sac,atq,td3,ddpg,ppo,rpo.
defaults:
  - override /algo: sac
  - override /estimator: atq
