# @package _global_
# CPU-scale evidence for the SAC family: CrossQ vs ATQ-CrossQ on HalfCheetah-v5 (the online
# study's task where its SAC arm learns steadily inside 50k frames), 3 seeds each, 50k frames:
#   python sota_scripts/atq_sac_online.py -m experiment=cpu_study_crossq
#   python sota_scripts/study.py aggregate runs/cpu_study_crossq/HalfCheetah-v5/<stamp> --out docs/results --csv crossq_study.csv
#   python sota_scripts/study.py resume runs/cpu_study_crossq/HalfCheetah-v5/<stamp> | xargs -d '\n' -P 2 -I{} sh -c '{}'
#
# CrossQ's published settings (conf/online/loss/crossq.yaml: no target networks, BatchRenorm critics with
# momentum 0.01, lr 1e-3 with Adam betas (0.5, 0.999), the actor updated every 3rd update) with the CPU
# study's sizes instead of the paper's (cpu_study_halfcheetah.yaml): 64x64 actor AND critics (the paper:
# critics 2 x 2048, actor 2 x 256), batch 128 (the paper: 256), 5k random frames, alpha_lr 1e-3. The same
# for both arms; ATQ's M=5 and beta=0.0004 as in cpu_study_halfcheetah.yaml (b = 4 for R < 334, 3 up to
# 1175, 2 up to 2452). No QMC arm: the comparison the issue asks for is the loss's own one-sample term vs ATQ.
defaults:
  - override /env: halfcheetah
  - override /loss: crossq
  - override /hydra/launcher: joblib_local

env:
  max_level: 5
  beta: 0.0004

collector:
  total_frames: 50_000
  init_random_frames: 5000
  frames_per_batch: 100
replay_buffer:
  size: 100_000
optim:
  batch_size: 128
  alpha_lr: 1.0e-3
network:
  num_cells: 64
  depth: 2
loss:
  critic_num_cells: 64
  actor_critic_dtype: null
eval:
  interval_frames: 5000
  episodes: 5
  num_envs: 1               # one env, episode after episode: as the committed study runs
checkpoint:
  interval_frames: 5000
  keep: 2
logger:
  log_interval_frames: 1000
progress_bar: false
num_threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweep:
    dir: runs/cpu_study_crossq/${env.name}/${now:%Y%m%d-%H%M%S}
    subdir: ${loss.name}-${estimator.kind}_seed${seed}
  sweeper:
    params:
      estimator: atq,sac
      seed: 0,1,2
