# @package _global_
# The published-reference check of TD3 and DDPG (docs/results/online_baselines_reference.md): HalfCheetah-v5,
# 50k frames, the references' sizes and settings (256 x 256, batch 256, lr 3e-4, tau 0.005, 25k random
# frames, one update per frame after them), evaluated as Fujimoto et al. (10 deterministic episodes every
# 5k frames). References, deterministic test returns at 50k frames: Fujimoto's TD3 curve, 3352
# (HalfCheetah-v1), and Tianshou's MuJoCo benchmark (HalfCheetah-v3): TD3 3891, DDPG 4523.
#   python sota_scripts/atq_sac_online.py -m experiment=reference_td3_ddpg
defaults:
  - override /env: halfcheetah
  - override /algo: td3
  - override /hydra/launcher: joblib_local

collector:
  total_frames: 50_000
  init_random_frames: 25_000
  frames_per_batch: 1000
replay_buffer:
  size: 1_000_000
eval:
  interval_frames: 5000
  episodes: 10
checkpoint:
  interval_frames: 25_000
  keep: 1
logger:
  log_interval_frames: 5000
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
      algo: td3,ddpg
      seed: 0,1,2
