# @package _global_
# CPU-scale offline evidence study on the local halfcheetah-medium-replay file (make_dataset.py medium-replay
# from the online study's HalfCheetah SAC seed-0 run at 35k frames: 35 episodes, normalized 8.9), where the
# SAC-N backbone learns at CPU sizes (on the local medium file it does not; docs/results/offline_data_fraction_pilot.md).
# ATQ vs SAC-N at two data fractions (whole episodes, chosen by the seed), CQL / IQL / BC beside them:
#   python sota_scripts/atq_sac_offline.py -m experiment=cpu_offline_study_medium_replay hydra.sweep.dir=runs/mr_study
#   python sota_scripts/atq_sac_offline.py -m experiment=cpu_offline_study_medium_replay algo=cql,iql,bc \
#       dataset.fraction=1.0 seed=0,1,2 hydra.sweep.dir=runs/mr_study_baselines
#   python sota_scripts/study.py records runs/mr_study --out docs/results/runs/offline_mr
#   python sota_scripts/study.py offline docs/results/runs/offline_mr --out docs/results
# The same commands launched again continue the sweeps (finished runs are kept, stopped ones resume).
#
# Sizes as cpu_offline_study.yaml (2 x 64 networks, batch 256, 10 critics for SAC-N and ATQ: CORL's
# halfcheetah setting; CQL / IQL keep their two critics, BC has none). optim.num_updates=15000: where the
# SAC-N pilot's score stopped rising (74.0 at 15k, 75.4 at 17.5k, 63.1 at 25k; seed 0, 100 %). The smaller
# fraction is 0.5 (18 of the 35 episodes): at 0.3 (10 episodes) SAC-N did not learn in 25k updates (10.6
# at 2.5k, -3.3 at 25k), at 0.5 it reached 72.0 at 15k (docs/results/offline_medium_replay_study.md).
#
# M and beta: the runs' returns lie in about -300..1500 here (normalized 0..75), the data's -75: with M=5
# and beta=0.001 (R_ref = 0) eq. 11 gives b = 4 (32 points) for R < 134, 3 (20 points) up to 470, 2 (13
# points) up to 981 and 1 (8.25 points) above, so b moves over the returns these runs reach.
defaults:
  - override /dataset: local_halfcheetah_medium_replay
  - override /hydra/launcher: joblib_local

dataset:
  beta: 0.001
  max_level: 5
  num_qvalue_nets: 10

optim:
  num_updates: 15_000
  batch_size: 256
network:
  num_cells: 64
  depth: 2

eval:
  interval_updates: 2500     # 5 deterministic episodes of 1000 steps
  episodes: 5
  final_episodes: 10
  num_envs: 1                # one env, episode after episode: as the committed study runs
checkpoint:
  interval_updates: 2500
  keep: 1
logger:
  log_interval_updates: 500
progress_bar: false
num_threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweep:
    dir: runs/offline_study_mr/${now:%Y%m%d-%H%M%S}
    subdir: frac${dataset.fraction}_${algo.name}_seed${seed}
  sweeper:
    params:
      algo: atq,sac_n
      dataset.fraction: 1.0,0.5
      seed: 0,1,2,3,4
