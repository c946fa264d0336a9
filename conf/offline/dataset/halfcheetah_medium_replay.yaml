# D4RL halfcheetah-medium-replay-v2. Paper Table 3: beta=0.0000667, M=8. CORL SAC-N: 10 critics.
defaults:
  - halfcheetah_medium
  - _self_
name: halfcheetah-medium-replay
dataset_id: halfcheetah-medium-replay-v2
