# Minari mujoco/halfcheetah/medium-v0 (new data on HalfCheetah-v5, not D4RL: its scores use the
# dataset's own ref_min_score/ref_max_score and do not compare with D4RL numbers).
# Read from the local Minari store; dataset.download=true fetches it (needs a network).
defaults:
  - halfcheetah_medium
  - _self_
name: minari-halfcheetah-medium
source: minari
dataset_id: mujoco/halfcheetah/medium-v0
