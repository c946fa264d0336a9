# @package _global_
# IQL (Kostrikov et al. 2021) through TorchRL's IQLLoss: twin critics, a state-value network trained by
# expectile regression, advantage-weighted regression of the actor (a TanhNormal policy, as CORL's
# iql_deterministic: false). Settings: CORL's configs/offline/iql/halfcheetah/medium_v2.yaml (beta 3,
# iql_tau 0.7, lr 3e-4 everywhere, tau 0.005, MSE). Deviations: the recipe's network sizes (CORL: 2 x 256),
# no cosine decay of the actor's lr and no state normalization.
defaults:
  - override /estimator: sac
algo:
  name: iql
  temperature: 3.0          # beta
  expectile: 0.7            # iql_tau
  num_qvalue_nets: 2
optim:
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4         # critics and the value network
  alpha_lr: 3.0e-4          # unused (IQL has no temperature to learn)
