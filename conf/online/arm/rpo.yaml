# @package _global_
# Figure 2's RPO arm: algo=rpo with its settings of conf/online/algo/rpo.yaml; no estimator (estimator=sac: the
# actor term is RPO's own, the estimator group unused).
# An arm is one (algo, estimator) pair; experiment=fig2 sweeps arm=sac,atq,td3,ddpg,ppo,rpo.
defaults:
  - override /algo: rpo
  - override /estimator: sac
