# @package _global_
# TQC (Kuznetsov et al., ICML 2020) through ATQTQCLoss: TorchRL's TQCLoss with the estimator group's actor
# term (estimator=sac is exactly TQCLoss; the actor's value is the mean over critics and quantiles). The
# paper's MuJoCo settings: 5 critics of 25 quantiles, the top 2 quantiles of each critic dropped from the
# Bellman target (the paper's default; it tunes this per task: 0 on HalfCheetah, 5 on Hopper), lr 3e-4,
# batch 256, target networks with tau 0.005. Deviation: the recipe's network sizes (the paper: critics
# 3 x 512, actor 2 x 256).
loss:
  name: tqc
  num_quantiles: 25
  top_quantiles_to_drop_per_net: 2
network:
  num_qvalue_nets: 5
