# D4RL walker2d-medium-replay-v2. Paper Table 3: beta=0.0003, M=8. CORL SAC-N: 20 critics.
defaults:
  - halfcheetah_medium
  - _self_
name: walker2d-medium-replay
dataset_id: walker2d-medium-replay-v2
env_name: Walker2d-v5
beta: 0.0003
num_qvalue_nets: 20
