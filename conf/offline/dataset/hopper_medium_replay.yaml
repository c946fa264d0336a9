# D4RL hopper-medium-replay-v2. Paper Table 3: beta=0.0003, M=8. CORL SAC-N: 200 critics.
defaults:
  - halfcheetah_medium
  - _self_
name: hopper-medium-replay
dataset_id: hopper-medium-replay-v2
env_name: Hopper-v5
beta: 0.0003
num_qvalue_nets: 200
