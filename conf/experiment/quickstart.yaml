# @package _global_
# First run: InvertedPendulum-v5 on a CPU, ATQ with M=4 (at most 16 points per actor update: the
# actor term costs about linear in points x batch on a CPU, so the paper's M=10 is a GPU setting).
# Smaller than the paper's SAC (64x64 networks, batch 128) so that an update costs ~16 ms (SAC) to
# ~24 ms (ATQ, 16 points) on a loaded 2-core CPU instead of ~40 / ~130 ms at 256x256, batch 256.
#   python sota_scripts/atq_sac_online.py experiment=quickstart
#   python sota_scripts/atq_sac_online.py experiment=quickstart estimator=sac
defaults:
  - override /env: inverted_pendulum
collector:
  total_frames: 15_000
  init_random_frames: 1000
  frames_per_batch: 100
replay_buffer:
  size: 100_000
optim:
  batch_size: 128
  # log(alpha) at lr 3e-4 decays by at most ~3e-4 per update: alpha was still 0.15 after 8k
  # updates and the entropy bonus dominated the 1-per-step reward (measured: neither ATQ nor SAC
  # passed an eval return of 175 in 15k frames). 1e-3 is CleanRL's SAC value for alpha.
  alpha_lr: 1.0e-3
network:
  num_cells: 64
eval:
  interval_frames: 1000
  episodes: 5
checkpoint:
  interval_frames: 5000
logger:
  log_interval_frames: 500
