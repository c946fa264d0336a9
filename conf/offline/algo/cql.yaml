# @package _global_
# CQL (Kumar et al. 2020) through TorchRL's CQLLoss (two critics, SAC's one-sample actor term).
# Settings: CORL's configs/offline/cql/halfcheetah/medium_v2.yaml (cql_alpha 10, cql_n_actions 10,
# cql_temp 1, no Lagrange, no max-backup, no entropy in the backup, policy_lr 3e-5, qf_lr 3e-4,
# bc_steps 0, MSE critic loss). Deviations: the recipe's network sizes for every algorithm (CORL: 3 x 256
# for both; orthogonal init) and no state normalization (CORL normalizes states).
defaults:
  - override /estimator: sac
algo:
  name: cql
  min_q_weight: 10.0        # CORL cql_alpha
  temperature: 1.0          # cql_temp
  num_random: 10            # cql_n_actions
  with_lagrange: false      # cql_lagrange
  lagrange_thresh: 0.0      # cql_target_action_gap (unused without Lagrange)
  max_q_backup: false       # cql_max_target_backup
  deterministic_backup: true   # backup_entropy: false
optim:
  actor_lr: 3.0e-5          # policy_lr
  critic_lr: 3.0e-4         # qf_lr
  alpha_lr: 3.0e-4
