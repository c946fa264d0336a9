# @package _global_
# Figure 2's DDPG arm: algo=ddpg with its settings of conf/online/algo/ddpg.yaml; no estimator (estimator=sac: the
# actor term is DDPG's own, the estimator group unused).
# An arm is one (algo, estimator) pair; experiment=fig2 sweeps arm=sac,atq,td3,ddpg,ppo,rpo.
defaults:
  - override /algo: ddpg
  - override /estimator: sac
