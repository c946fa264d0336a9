# @package _global_
# RPO (Rahman & Xue 2022; CleanRL's rpo_continuous_action.py): PPO whose actor mean is perturbed by
# U(-rpo_alpha, rpo_alpha) when the stored actions are evaluated again in the update (not at collection,
# not at evaluation), rpo_alpha 0.5 as CleanRL. CleanRL notes that rpo_alpha 0.01 suits Hopper better
# than 0.5 (algo.rpo_alpha=0.01).
# The actor is CleanRL's: a Normal in action space (distribution: normal), its samples clipped to the
# action bounds by the env, its mean clipped at evaluation. (With PPO's TanhNormal, distribution:
# tanh_normal, the noise lands on the pre-tanh mean and a Hopper run collapsed once the scale grew to ~2.)
# Every other setting is conf/algo/ppo.yaml's, TorchRL's sota-implementations/ppo defaults, with its
# deviations. Deviations from CleanRL's script, which are its PPO's differences from TorchRL's:
#  - TorchRL's PPO settings: critic coefficient 0.25 (CleanRL 0.5), no value clipping (CleanRL clips),
#    no gradient clipping (CleanRL 0.5), no reward normalization (CleanRL normalizes and clips rewards),
#    TorchRL's initialization (gains 1 / 0.01; CleanRL sqrt(2) and 0.01 / 1 on the last layers);
#  - the noise comes from the learner's generator (saved in checkpoints), not torch's global one.
# No estimator: the actor term is PPO's clipped surrogate.
defaults:
  - override /estimator: sac
run_label: rpo
algo:
  name: rpo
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
  max_grad_norm: null
  num_cells: 64
  depth: 2
  activation: tanh
  normalize_observations: true
  distribution: normal           # CleanRL's Normal actor, clipped by the env (tanh_normal: PPO's TanhNormal)
  rpo_alpha: 0.5                 # CleanRL: 0.01 suits Hopper better than 0.5
