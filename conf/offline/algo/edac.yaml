# @package _global_
# EDAC (An et al. 2021) through torchrl_atq.objectives.EDACLoss: SAC-N's N critics (dataset.num_qvalue_nets;
# CORL: 10 on HalfCheetah) plus eta x the ensemble-gradient diversity term. Settings: CORL's
# configs/offline/edac/halfcheetah/medium_replay_v2.yaml (eta 1, actor / critic / alpha lr 3e-4, batch 256,
# tau 0.005, no reward normalization). Deviations: the recipe's network sizes (CORL: 3 x 256) and its
# budget. estimator=atq puts the ATQ actor term on it (edac-atq; not in the paper).
defaults:
  - override /estimator: sac
algo:
  name: edac
  eta: 1.0                  # CORL eta (hopper: 5.0)
