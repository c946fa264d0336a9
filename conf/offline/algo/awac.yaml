# @package _global_
# AWAC (Nair et al. 2020) through torchrl_atq.objectives.AWACLoss: twin critics without entropy and an
# actor fit by exp(A / lambda)-weighted likelihood (clipped at 100). Settings: CORL's
# configs/offline/awac/halfcheetah/medium_replay_v2.yaml (awac_lambda 0.3333, lr 3e-4, batch 256, tau 0.005)
# and awac.py's Gaussian actor (state-independent std, no tanh). Deviations: the recipe's network sizes
# (CORL: 3 x 256 actor, 2 x 256 critics) and its budget. No estimator: its actor term is not SAC's.
defaults:
  - override /estimator: sac
algo:
  name: awac
  awac_lambda: 0.3333       # CORL awac_lambda
  exp_adv_max: 100.0        # CORL exp_adv_max
  num_qvalue_nets: 2        # AWAC's twin critics
optim:
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4
