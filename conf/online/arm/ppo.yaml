# @package _global_
# Figure 2's PPO arm: algo=ppo with its settings of conf/online/algo/ppo.yaml; no estimator (estimator=sac: the
# actor term is PPO's own, the estimator group unused).
# An arm is one (algo, estimator) pair; experiment=fig2 sweeps arm=sac,atq,td3,ddpg,ppo,rpo.
defaults:
  - override /algo: ppo
  - override /estimator: sac
