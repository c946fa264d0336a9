# @package _global_
# CPU-scale offline evidence study: the paper's Table 1 (data fractions of halfcheetah-medium) on the
# local halfcheetah-medium file that make_dataset.py builds from the online study's HalfCheetah SAC run
# (docs/results/cpu_study.md, "The local HalfCheetah datasets"). Two sweeps, two jobs at a time:
#   python sota_scripts/atq_sac_offline.py -m experiment=cpu_offline_study                       # ATQ, SAC-N x 5 seeds
#   python sota_scripts/atq_sac_offline.py -m experiment=cpu_offline_study algo=cql,iql,bc seed=0,1,2
#   python sota_scripts/study.py records runs/offline_study/<stamp> --out docs/results/runs/offline
#   python sota_scripts/study.py offline docs/results/runs/offline --out docs/results
#   python sota_scripts/study.py resume runs/offline_study/<stamp> | xargs -d '\n' -P 2 -I{} sh -c '{}'
#
# Reduced from the paper / CORL for a 2-core CPU (the same for every algorithm): 2 x 64 networks (the
# behaviour policy's size; CORL: 3 x 256), batch 256 (CORL's), optim.num_updates from the pilot (CORL:
# 3M / 1M), 10 critics for SAC-N and ATQ (CORL's SAC-N halfcheetah setting); CQL and IQL keep their
# published two critics, BC has none. The data fraction keeps whole episodes, chosen by the run's seed.
#
# M and beta. The paper (Table 3: M=8, beta=0.0000667) has 256 points at its top level and is sized for
# returns of ~5000-6000; here the behaviour policy returns ~500-800 and the runs' returns lie in about
# -300..1500. With M=5 and beta=0.001 (R_ref = 0) eq. 11 gives b = 4 (32 points) for R < 134, 3 (20
# points) up to 470, 2 (13 points) up to 981 and 1 (8.25 points) above: b moves over those returns.
defaults:
  - override /dataset: local_halfcheetah_medium
  - override /hydra/launcher: joblib_local

dataset:
  path: data/halfcheetah-medium-local.hdf5
  beta: 0.001
  max_level: 5
  num_qvalue_nets: 10

optim:
  num_updates: 20_000
  batch_size: 256
network:
  num_cells: 64
  depth: 2

eval:
  interval_updates: 1000     # 5 deterministic episodes of 1000 steps
  episodes: 5
  final_episodes: 10
  num_envs: 1                # one env, episode after episode: as the committed study runs
checkpoint:
  interval_updates: 5000
  keep: 1
logger:
  log_interval_updates: 500
progress_bar: false
num_threads: 1

hydra:
  launcher:
    n_jobs: 2
  sweep:
    dir: runs/offline_study/${now:%Y%m%d-%H%M%S}
    subdir: frac${dataset.fraction}_${algo.name}_seed${seed}   # no estimator.kind: the algo group sets it
  sweeper:
    params:
      algo: atq,sac_n
      dataset.fraction: 0.1,1.0
      seed: 0,1,2,3,4
