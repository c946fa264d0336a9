env:
  name: Hopper-v5
  beta: 0.0007
  max_level: 5
  solved_return: null
estimator:
  kind: sac
  max_level: 5
  beta: 0.0007
  return_reference: 0.0
  base_level: 0
  scramble: owen
  level_decay: 1.0
seed: 2
run_label: td3
device: null
num_threads: 1
resume: null
restart: false
progress_bar: false
collector:
  total_frames: 50000
  init_random_frames: 5000
  frames_per_batch: 100
  num_workers: 1
  num_envs: 1
  max_episode_steps: 1000
replay_buffer:
  size: 100000
  storage: tensor
  scratch_dir: null
optim:
  utd_ratio: 1.0
  batch_size: 128
  lr: 0.001
  weight_decay: 0.0
  adam_eps: 1.0e-08
  adam_betas:
  - 0.9
  - 0.999
  gamma: 0.99
  target_update_polyak: 0.995
  alpha_init: 1.0
  alpha_lr: 0.001
  max_grad_norm: null
network:
  num_cells: 64
  depth: 2
  activation: relu
  num_qvalue_nets: 2
  scale_lb: 0.0001
loss:
  name: sac
  critic_num_cells: null
  batch_renorm_momentum: null
  policy_delay: 1
  num_quantiles: null
  top_quantiles_to_drop_per_net: null
  actor_critic_call: auto
  deactivate_vmap: false
  actor_critic_dtype: null
  actor_chunk_rows: auto
eval:
  interval_frames: 2500
  episodes: 5
  num_envs: 1
  video: false
checkpoint:
  interval_frames: 10000
  keep: 2
logger:
  backend: csv
  project: torchrl-atq
  wandb_mode: online
  log_interval_frames: 1000
compile:
  compile: false
  scope: loss
  compile_mode: default
  backend: inductor
  cudagraphs: false
algo:
  name: td3
  exploration_noise: 0.1
  policy_noise: 0.2
  noise_clip: 0.5
study:
  qmc_base_level: 4
  base_level_of:
    sac: 0
    atq: adaptive
    qmc: 4
