# @package _global_
# Figure 2's TD3 arm: algo=td3 with its settings of conf/online/algo/td3.yaml; no estimator (estimator=sac: the
# actor term is TD3's own, the estimator group unused).
# An arm is one (algo, estimator) pair; experiment=fig2 sweeps arm=sac,atq,td3,ddpg,ppo,rpo.
defaults:
  - override /algo: td3
  - override /estimator: sac
