dataset:
  name: local-halfcheetah-medium-replay
  source: hdf5
  dataset_id: null
  path: data/halfcheetah-medium-replay-local.hdf5
  root: null
  download: false
  env_name: HalfCheetah-v5
  fraction: 1.0
  fraction_seed: null
  terminate_on_end: false
  ref_min_score: null
  ref_max_score: null
  beta: 0.001
  max_level: 5
  num_qvalue_nets: 10
estimator:
  kind: sac
  max_level: 5
  beta: 0.001
  return_reference: 0.0
  base_level: 0
  scramble: owen
  level_decay: 1.0
seed: 4
device: null
num_threads: 1
resume: null
restart: false
progress_bar: false
env:
  name: HalfCheetah-v5
  beta: 0.001
  max_level: 5
scheduler:
  feed: eval
optim:
  num_updates: 15000
  batch_size: 256
  actor_lr: 0.0003
  critic_lr: 0.0003
  alpha_lr: 0.0003
  gamma: 0.99
  target_update_polyak: 0.995
  alpha_init: 1.0
  max_grad_norm: null
network:
  num_cells: 64
  depth: 2
  activation: relu
  num_qvalue_nets: 10
  scale_lb: 0.0001
loss:
  actor_critic_call: auto
  deactivate_vmap: false
  actor_critic_dtype: null
  actor_chunk_rows: auto
compile:
  compile: false
  scope: loss
  compile_mode: default
  backend: inductor
eval:
  interval_updates: 2500
  episodes: 5
  final_episodes: 10
  num_envs: 1
  max_steps: 1000
  video: false
checkpoint:
  interval_updates: 2500
  keep: 1
logger:
  backend: csv
  project: torchrl-atq
  wandb_mode: online
  log_interval_updates: 500
algo:
  name: dt
  context: 20
  n_embd: 128
  n_layer: 3
  n_head: 1
  n_inner: 512
  activation: relu
  n_positions: 1024
  dropout: 0.1
  lr: 0.0001
  weight_decay: 0.0005
  warmup_steps: 10000
  grad_clip: 0.25
  reward_scale: 0.001
  target_return: null
  target_return_factor: 1.2
  batch_size: 64
