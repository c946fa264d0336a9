# @package _global_
# CPU-scale evidence study on Hopper-v5: SAC vs ATQ (adaptive b) vs plain QMC with a fixed
# number of points matched to ATQ's mean, 5 seeds each, 50k frames, identical networks / batch / learning
# rates / frames / evaluation for every arm. 15 runs, two at a time (joblib, one torch thread each):
#   python sota_scripts/atq_sac_online.py -m experiment=cpu_study_hopper
#   python sota_scripts/study.py aggregate runs/cpu_study/Hopper-v5/<stamp> --out docs/results
# A stopped sweep (SIGTERM / Ctrl-C / reboot): every run checkpoints each 10k frames; print the command
# that continues each unfinished run (resume=<run dir>) and starts each job that never began, run two at
# a time:
#   python sota_scripts/study.py resume runs/cpu_study/Hopper-v5/<stamp> | xargs -d '\n' -P 2 -I{} sh -c '{}'
#
# Reduced from the paper (about 3 CPU-hours for this task at the earlier Hopper runs' speed, up to 9 on a
# heavily loaded machine: docs/results/cpu_study.md):
# 64x64 networks (paper 256x256), batch 128 (256), 50k frames (1M), M=5 (10), lr 1e-3 (3e-4), alpha_lr 1e-3
# (3e-4: too slow for 45k updates, measured in the quickstart), 5k random frames. The same for every arm.
# lr 1e-3 (Tianshou's MuJoCo SAC setting) because SAC at 3e-4 stays on Hopper's 200-300 plateau at this
# size: SAC pilots, one seed each (docs/results/pilots/Hopper-v5/, docs/results/cpu_study.md):
#   64x64, batch 128, lr 3e-4: 267 at 50k frames, 640 at 100k (17 min per run)
#   256x256, batch 256, lr 3e-4: 586 at 50k, 1151 at 100k (35 min per run; ATQ/QMC arms unaffordable)
#   64x64, batch 128, lr 1e-3 (this preset): 1539 and 473 at 50k (seeds 0, 1; 400-950 from 25k frames on;
#   1004 s and 914 s per run, two at a time on the 2-core machine of 2026-12-17)
#
# M and beta. Eq. 11 here is b = min(M-1, floor((M-1) exp(-beta R) + 1/2)) (R_ref = 0: Hopper's returns
# are >= 0). The paper's Hopper run (Table 2, M=10, beta=0.0003333) reaches R ~ 3300 in 1M frames, where
# exp(-beta R) = 0.33: b goes from M-1 down to a third of it. Hopper at 50k frames reaches R ~ 200-1500,
# so beta is rescaled by 3300/1500 ~ 2.2 to make the same descent inside that range: beta = 0.0007.
# With M=5: b = 4 (32 points) for R < 191, 3 (20 points) up to 671, 2 (13 points) up to 1401, 1 (8.25)
# up to 2970 (expected evaluated points of eq. 9, torchrl_atq.estimators.expected_evaluated_points(5, b)).
# Table 2's beta unchanged would keep b = 4 up to R = 400 and reach b = 2 only at 1410.
#
# The QMC arm. Its points should equal ATQ's measured mean points per update rounded to a power of two
# (log2 rounded to the nearest integer). Default 16 (study.qmc_base_level=4): the committed ATQ runs'
# measured mean, 21.82 points per update, rounded (docs/results/cpu_study.md), so the one command above
# reproduces the table's QMC-16 arm; eq. 9's expected evaluated points averaged over returns 200-1500 is
# 14.8 (b = 3 or 2), 16 rounded too. Matched to a new measurement (another task, other settings), in two
# steps (the same study; study.py aggregates both sweep dirs together):
#   python sota_scripts/atq_sac_online.py -m experiment=cpu_study_hopper estimator=sac,atq
#   python sota_scripts/study.py aggregate runs/cpu_study/Hopper-v5/<stamp1> --out runs/pilot   # ATQ's mean_points_per_update
#   python sota_scripts/atq_sac_online.py -m experiment=cpu_study_hopper estimator=qmc study.qmc_base_level=<round(log2 mean)>
#   python sota_scripts/study.py aggregate runs/cpu_study/Hopper-v5/<stamp1> runs/cpu_study/Hopper-v5/<stamp2> --out docs/results
# (a finished run's summary.json also has mean_points_per_update; 0 <= level <= M = 5: 32 points is b = M). A single
# run outside a sweep: experiment=cpu_study_hopper estimator=qmc seed=0 [study.qmc_base_level=...]. Not
# estimator.base_level=<log2 n> inside this sweep: it would fix ATQ's b too.
defaults:
  - override /env: hopper
  - override /hydra/launcher: joblib_local

study:
  qmc_base_level: 4      # 2^4 = 16 points per actor update for the QMC arm
  # estimator.base_level per arm (looked up by estimator.kind below)
  base_level_of:
    sac: 0               # unused by SAC
    atq: adaptive        # eq. 11
    qmc: ${study.qmc_base_level}

env:
  max_level: 5
  beta: 0.0007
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
  lr: 1.0e-3
  alpha_lr: 1.0e-3
network:
  num_cells: 64
  depth: 2
loss:
  # Exact (float32) critic evaluations on the actor term, for every arm. Not auto (bfloat16 on this AMX
  # CPU): SAC's actor term never autocasts (it is SACLoss), so bf16 would give ATQ/QMC alone an extra
  # gradient error, 0.6-1.0x the 16-32-point QMC estimator's own RMSE on a trained Hopper critic
  # (benchmarks/results/precision/precision_accuracy_trained_hopper.csv): the very difference this study
  # measures. Nor was bf16 measurably faster at 64x64 here (one Hopper pilot run each, 32 points, 1100
  # updates under load: 68 ms bf16 vs 48 ms fp32 per update, env steps included). Speed over that:
  # loss.actor_critic_dtype=auto on the command line (for every arm; study.py refuses mixed settings).
  actor_critic_dtype: null
eval:
  interval_frames: 2500      # 20 evaluations: the return curve and its area (study.py)
  episodes: 5
  num_envs: 1               # one env, episode after episode: as the committed study runs
checkpoint:
  interval_frames: 10_000
  keep: 2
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
      estimator: atq,sac,qmc   # the longest runs first, so two jobs stay busy to the end
      seed: 0,1,2,3,4
