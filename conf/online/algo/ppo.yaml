# @package _global_
# PPO (Schulman et al. 2017) through TorchRL's ClipPPOLoss and GAE, with the defaults of TorchRL's
# sota-implementations/ppo (config_mujoco.yaml, utils_mujoco.py): 2048 frames per batch, 10 epochs of
# minibatches of 64 (a new permutation each epoch), GAE lambda 0.95 recomputed at every epoch, clip 0.2,
# critic coefficient 0.25, no entropy bonus, Adam lr 3e-4 (eps 1e-5) annealed linearly to 0 over the
# run's updates, no gradient clipping, 64x64 tanh networks with orthogonal initialization, a TanhNormal
# actor with a state-independent scale (distribution: normal gives CleanRL's clipped Normal instead); gamma is the recipe's optim.gamma (0.99, as TorchRL's).
# Deviations from TorchRL's script:
#  - observation normalization is a module at the front of both networks, updated by the learner with
#    each batch's observations (exact running mean and variance, no decay; TorchRL's VecNorm has decay
#    0.99999 and updates at every env step), std floor sqrt(1e-2) and clip at +-10 as TorchRL's; the
#    batch's log-probs are recomputed under the new statistics before the update;
#  - one Adam over the actor and the critic (TorchRL groups two Adams of the same settings: the same steps);
#  - the recipe's evaluation (its episodes, env seeds and schedule) instead of TorchRL's test_interval.
# No estimator: the actor term is PPO's clipped surrogate.
defaults:
  - override /estimator: sac
run_label: ppo
algo:
  name: ppo
  frames_per_batch: 2048
  num_epochs: 10
  minibatch_size: 64
  gae_lambda: 0.95
  clip_epsilon: 0.2
  critic_coeff: 0.25
  entropy_coeff: 0.0
  loss_critic_type: l2
  lr: 3.0e-4
  adam_eps: 1.0e-5
  anneal_lr: true
  max_grad_norm: null            # a number: clip the gradients' global norm (CleanRL: 0.5)
  num_cells: 64
  depth: 2
  activation: tanh
  normalize_observations: true
  distribution: tanh_normal      # TorchRL's TanhNormal; normal: CleanRL's Normal, its samples clipped by the env
