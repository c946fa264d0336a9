hydra:
  run:
    dir: runs/${env.name}/${run_label}/seed${seed}/${now:%Y%m%d-%H%M%S}
  sweep:
    dir: runs/td3_ddpg-20261221-hopper
    subdir: ${run_label}_seed${seed}
  launcher:
    _target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
    n_jobs: 1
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
      estimator: atq,sac,qmc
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
    - hydra.launcher.n_jobs=1
    - hydra.sweep.dir=runs/td3_ddpg-20261221-hopper
    - hydra.mode=MULTIRUN
    task:
    - experiment=cpu_study_hopper
    - algo=td3,ddpg
    - estimator=sac
  job:
    name: atq_sac_online
    chdir: false
    override_dirname: algo=td3,ddpg,estimator=sac,experiment=cpu_study_hopper
    id: ???
    num: ???
    config_name: online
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
    - path: conf/online
      schema: file
      provider: main
    - path: ''
      schema: structured
      provider: schema
    output_dir: ???
    choices:
      experiment: cpu_study_hopper
      algo: sac
      loss: sac
      estimator: sac
      env: hopper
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
env:
  name: Hopper-v5
  beta: 0.0007
  max_level: 5
  solved_return: null
estimator:
  kind: sac
  max_level: ${env.max_level}
  beta: ${env.beta}
  return_reference: ${oc.select:env.return_reference,0.0}
  base_level: ${study.base_level_of.${estimator.kind}}
  scramble: owen
  level_decay: 1.0
seed: 0
run_label: ${estimator.kind}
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
  name: sac
study:
  qmc_base_level: 4
  base_level_of:
    sac: 0
    atq: adaptive
    qmc: ${study.qmc_base_level}
