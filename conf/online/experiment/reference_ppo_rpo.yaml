# @package _global_
# The published-reference check of PPO and RPO (docs/results/online_baselines_reference.md): Hopper-v5, 1M frames
# at PPO's own settings (conf/online/algo/ppo.yaml: TorchRL's sota PPO, 2048-frame batches, 64 x 64 tanh), against
# CleanRL's ppo_continuous_action (Hopper-v4, 1M steps, 3 seeds: 2383, its training episodes' return).
# RPO beside it with CleanRL's alpha 0.5; CleanRL's RPO docs suggest alpha 0.01 for Hopper (algo.rpo_alpha=0.01).
# The run trains 488 whole batches (999,424 frames), as CleanRL's num_iterations; deterministic evaluations
# of 10 episodes at the first batch end 20k frames after the last.
#   python sota_scripts/atq_sac_online.py -m experiment=reference_ppo_rpo
defaults:
  - override /env: hopper
  - override /algo: ppo
  - override /hydra/launcher: joblib_local

collector:
  total_frames: 1_000_000
eval:
  interval_frames: 20_000
  episodes: 10
checkpoint:
  interval_frames: 100_000
  keep: 1
logger:
  log_interval_frames: 20_000
progress_bar: false
num_threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweep:
    dir: runs/reference/${env.name}/${now:%Y%m%d-%H%M%S}
    subdir: ${algo.name}_seed${seed}
  sweeper:
    params:
      algo: ppo,rpo
      seed: 0,1,2
