hydra:
  run:
    dir: runs/offline/${dataset.name}/${algo.name}-${estimator.kind}/frac${dataset.fraction}/seed${seed}/${now:%Y%m%d-%H%M%S}
  sweep:
    dir: runs/offline_dt
    subdir: frac${dataset.fraction}_${algo.name}_seed${seed}
  launcher:
    _target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
    n_jobs: 2
    backend: loky
    prefer: processes
    require: null
    verbose: 0
    timeout: null
    pre_dispatch: 2*n_jobs
    batch_size: auto
    temp_folder: null
    max_nbytes: null
    mmap_mode: r
  sweeper:
    _target_: hydra._internal.core_plugins.basic_sweeper.BasicSweeper
    max_batch_size: null
    params:
      algo: atq,sac_n
      dataset.fraction: 1.0,0.5
      seed: 0,1,2,3,4
  help:
    app_name: ${hydra.job.name}
    header: '${hydra.help.app_name} is powered by Hydra.

      '
    footer: 'Powered by Hydra (https://hydra.cc)

      Use --hydra-help to view Hydra specific help

      '
    template: '${hydra.help.header}

      == Configuration groups ==

      Compose your configuration from those groups (group=option)


      $APP_CONFIG_GROUPS


      == Config ==

      Override anything in the config (foo.bar=value)


      $CONFIG


      ${hydra.help.footer}

      '
  hydra_help:
    template: 'Hydra (${hydra.runtime.version})

      See https://hydra.cc for more info.


      == Flags ==

      $FLAGS_HELP


      == Configuration groups ==

      Compose your configuration from those groups (For example, append hydra/job_logging=disabled
      to command line)


      $HYDRA_CONFIG_GROUPS


      Use ''--cfg hydra'' to Show the Hydra config.

      '
    hydra_help: ???
  hydra_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][HYDRA] %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
    root:
      level: INFO
      handlers:
      - console
    loggers:
      logging_example:
        level: DEBUG
    disable_existing_loggers: false
  job_logging:
    version: 1
    formatters:
      simple:
        format: '[%(asctime)s][%(name)s][%(levelname)s] - %(message)s'
    handlers:
      console:
        class: logging.StreamHandler
        formatter: simple
        stream: ext://sys.stdout
      file:
        class: logging.FileHandler
        formatter: simple
        filename: ${hydra.runtime.output_dir}/${hydra.job.name}.log
    root:
      level: INFO
      handlers:
      - console
      - file
    disable_existing_loggers: false
  env: {}
  mode: MULTIRUN
  searchpath: []
  callbacks:
    forward_stop_to_workers:
      _target_: torchrl_atq.recipes.run.sweep_signals.ForwardStopToWorkers
  output_subdir: .hydra
  overrides:
    hydra:
    - hydra.launcher.n_jobs=2
    - hydra.sweep.dir=runs/offline_dt
    - hydra.mode=MULTIRUN
    task:
    - experiment=cpu_offline_study_medium_replay
    - algo=dt
    - dataset.fraction=1.0
    - seed=0,1,2,3,4
  job:
    name: atq_sac_offline
    chdir: false
    override_dirname: algo=dt,dataset.fraction=1.0,experiment=cpu_offline_study_medium_replay,seed=0,1,2,3,4
    id: ???
    num: ???
    config_name: offline
    env_set: {}
    env_copy: []
    config:
      override_dirname:
        kv_sep: '='
        item_sep: ','
        exclude_keys: []
  runtime:
    version: 1.3.8
    version_base: '1.3'
    cwd: .
    config_sources:
    - path: hydra.conf
      schema: pkg
      provider: hydra
    - path: conf/offline
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: ???
    choices:
      experiment: cpu_offline_study_medium_replay
      algo: dt
      estimator: sac
      dataset: local_halfcheetah_medium_replay
      hydra/env: default
      hydra/callbacks: null
      hydra/job_logging: default
      hydra/hydra_logging: default
      hydra/hydra_help: default
      hydra/help: default
      hydra/sweeper: basic
      hydra/launcher: joblib_local
      hydra/output: default
  verbose: false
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
  max_level: ${env.max_level}
  beta: ${env.beta}
  return_reference: ${oc.select:env.return_reference,0.0}
  base_level: 0
  scramble: owen
  level_decay: 1.0
seed: 0
device: null
num_threads: 1
resume: null
restart: false
progress_bar: false
env:
  name: ${dataset.env_name}
  beta: ${dataset.beta}
  max_level: ${dataset.max_level}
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
  num_qvalue_nets: ${dataset.num_qvalue_nets}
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
