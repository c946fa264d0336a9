# @package _global_
# First run: Pendulum-v1 on a CPU, ATQ with M=4 (at most 16 points per actor update: the actor term
# costs about linear in points x batch on a CPU, so the paper's M=10 is a GPU setting). It reaches
# the solved level (mean deterministic eval return >= -200 over 20 episodes) in 7k-9k frames with
# both ATQ and SAC; measured per seed in README.md and docs/results/online_quickstart.md.
# The base level: conf/shared/env/pendulum.yaml sets return_reference=-1600 and beta=0.0007, so eq. 11 on
# R - R_ref moves b from 3 (random policy, R ~ -1500) to 1 (R > -610) as the return rises.
# Smaller than the paper's SAC (64x64 networks, batch 128) so that an update costs ~16 ms (SAC) to
# ~24 ms (ATQ, 16 points) on a loaded 2-core CPU instead of ~40 / ~130 ms at 256x256, batch 256.
#   python sota_scripts/atq_sac_online.py experiment=quickstart
#   python sota_scripts/atq_sac_online.py experiment=quickstart estimator=sac
# Not InvertedPendulum-v5: with these networks SAC plateaus there at 70-110 for 15k frames
# (docs/results/online_quickstart.md).
defaults:
  - override /env: pendulum
collector:
  total_frames: 12_000
  init_random_frames: 1000
  frames_per_batch: 100
replay_buffer:
  size: 100_000
optim:
  batch_size: 128
  # log(alpha) at lr 3e-4 decays by at most ~3e-4 per update, too slow for a 10k-update run
  # (measured on InvertedPendulum-v5: alpha still 0.15 after 8k updates). 1e-3 is CleanRL's value.
  alpha_lr: 1.0e-3
network:
  num_cells: 64
eval:
  # every eval starts 20 episodes from new random initial angles: a policy that fails to swing up
  # from a few of them (return ~ -1000 each) stays far from the -200 mean, so "solved" is not luck
  interval_frames: 1000
  episodes: 20
checkpoint:
  interval_frames: 5000
logger:
  log_interval_frames: 500
