# @package _global_
# CPU-scale evidence study, second task: HalfCheetah-v5, the same design as
# cpu_study_hopper.yaml (read its comments first): SAC vs ATQ (adaptive b) vs plain QMC with a fixed number
# of points matched to ATQ's mean, 5 seeds each, 50k frames, identical settings for every arm. 15 runs:
#   python sota_scripts/atq_sac_online.py -m experiment=cpu_study_halfcheetah
#   python sota_scripts/study.py aggregate runs/cpu_study/HalfCheetah-v5/<stamp> --out docs/results
#   python sota_scripts/study.py resume runs/cpu_study/HalfCheetah-v5/<stamp> | xargs -d '\n' -P 2 -I{} sh -c '{}'
#
# Reduced from the paper as for Hopper: 64x64 networks, batch 128, 50k frames, M=5, alpha_lr 1e-3, 5k
# random frames. HalfCheetah episodes never terminate early (1000 steps each), so an evaluation costs
# 1000 steps per episode: 5 episodes every 5k frames.
#
# M and beta. The paper's HalfCheetah run (Table 2, M=10, beta=0.00015) reaches R ~ 11000 in 1M frames:
# exp(-beta R) = 0.19. SAC-like runs reach R ~ 2000-4000 by 50k frames, so beta is rescaled by
# 11000/4000 ~ 2.7: beta = 0.0004. With M=5 (R_ref = 0; the random policy's R ~ -300 keeps b = 4):
# b = 4 (32 points) for R < 334, 3 (20 points) up to 1175, 2 (13 points) up to 2452, 1 (8.25 points) up
# to 5198. Table 2's beta unchanged would keep b >= 3 up to R = 3130.
#
# The QMC arm: 2^study.qmc_base_level points, 32: the committed ATQ runs' measured mean, 23.75 points per
# update, rounded in log2 (docs/results/cpu_study.md), so the one command above reproduces the table's
# QMC-32 arm. Eq. 11's expectation before any run is lower (13-20 points over returns 500-2500, 32 while
# R < 334: 16 rounded); the early b = 4 updates push the measured mean up. For a new task, match it to
# the ATQ arm's measurement in two steps as in cpu_study_hopper.yaml.
defaults:
  - override /env: halfcheetah
  - override /hydra/launcher: joblib_local

study:
  qmc_base_level: 5      # 2^5 = 32 points per actor update for the QMC arm (ATQ's measured 23.75, rounded)
  base_level_of:
    sac: 0               # unused by SAC
    atq: adaptive        # eq. 11
    qmc: ${study.qmc_base_level}

env:
  max_level: 5
  beta: 0.0004
estimator:
  base_level: ${study.base_level_of.${estimator.kind}}

collector:
  total_frames: 50_000
  init_random_frames: 5000
  frames_per_batch: 100
replay_buffer:
  size: 100_000
optim:
  batch_size: 128
  lr: 3.0e-4
  alpha_lr: 1.0e-3
network:
  num_cells: 64
  depth: 2
loss:
  actor_critic_dtype: null   # exact for every arm: why not bf16, see cpu_study_hopper.yaml
eval:
  interval_frames: 5000      # 10 evaluations of 5 x 1000 steps
  episodes: 5
  num_envs: 1               # one env, episode after episode: as the committed study runs
checkpoint:
  # every 5k frames, all kept: the SAC seed-0 run's checkpoints are the behaviour policies of the local
  # halfcheetah-medium / medium-replay datasets (make_dataset.py), and every arm's checkpoints are where
  # benchmarks/estimator_accuracy.py --checkpoint measures the actor-gradient variance
  interval_frames: 5000
  keep: 10
logger:
  log_interval_frames: 1000
progress_bar: false
num_threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweep:
    dir: runs/cpu_study/${env.name}/${now:%Y%m%d-%H%M%S}
    subdir: ${run_label}_seed${seed}
  sweeper:
    params:
      estimator: sac,atq,qmc
      seed: 0,1,2,3,4
