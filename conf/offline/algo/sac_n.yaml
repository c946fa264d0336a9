# @package _global_
# SAC-N (An et al. 2021; CORL's sac_n.py): N critics, min over the ensemble, SAC's one-sample actor
# term; through the same loss as ATQ (ATQSACLoss with estimator=sac is TorchRL's SACLoss).
defaults:
  - override /estimator: sac
algo:
  name: sac_n
