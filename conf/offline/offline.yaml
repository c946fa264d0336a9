# Offline ATQ on an SAC-N backbone (sota_scripts/atq_sac_offline.py), D4RL-format / Minari datasets.
# Defaults: the paper's halfcheetah-medium run (Table 3: M=8, beta=0.0000667) with CORL's SAC-N
# settings (10 critics of 3x256, lr 3e-4, batch 256, 3M gradient steps). Examples:
#   python sota_scripts/atq_sac_offline.py dataset=hopper_medium_replay estimator=sac seed=1
#   python sota_scripts/atq_sac_offline.py dataset=local_halfcheetah_medium dataset.fraction=0.1
#   python sota_scripts/atq_sac_offline.py -m experiment=data_fraction
#   python sota_scripts/atq_sac_offline.py algo=cql      # or iql, bc, sac_n: the paper's baselines
# The algorithm group (conf/offline/algo/*.yaml): atq and sac_n are the SAC-N backbone with the actor term of
# the estimator group (atq sets estimator=atq, sac_n estimator=sac; any estimator kind can be given),
# cql / iql / bc are TorchRL's CQLLoss / IQLLoss / BCLoss with their published (CORL) settings.
# The estimator group is shared with the online recipe (conf/shared/estimator/*.yaml); it reads env.beta and
# env.max_level, which here come from the dataset config.
defaults:
  - dataset: halfcheetah_medium
  - estimator: atq
  - _self_
  - algo: atq
  - experiment: null

seed: 0
device: null          # null/auto: CUDA when available, else CPU
num_threads: 1        # torch.set_num_threads on CPU; null leaves torch's default
resume: null          # a run dir, its checkpoints/ dir or one checkpoint: continue that run
restart: false        # true: start over in a run dir that holds a run (its records are moved to <run dir>/.restarted/<time>/)
progress_bar: true

env:                  # the Gymnasium env the policy is evaluated in
  name: ${dataset.env_name}
  beta: ${dataset.beta}
  max_level: ${dataset.max_level}

scheduler:
  feed: eval          # eval: eq. 11 fed the latest evaluation return; dataset: the dataset's mean episode return

optim:
  num_updates: 3_000_000         # gradient steps (CORL SAC-N: 3M)
  batch_size: 256
  actor_lr: 3.0e-4
  critic_lr: 3.0e-4
  alpha_lr: 3.0e-4
  gamma: 0.99
  target_update_polyak: 0.995    # tau = 0.005
  alpha_init: 1.0
  max_grad_norm: null

network:
  num_cells: 256
  depth: 3                       # SAC-N / CORL: 3 hidden layers of 256
  activation: relu
  num_qvalue_nets: ${dataset.num_qvalue_nets}
  scale_lb: 1.0e-4

loss:
  # how ATQ's actor term calls the critics on the [points, batch] rows: auto (ATQSACLoss's rule: one
  # call per critic on the CPU or for <= 4 critics, vmap otherwise), vmap or loop. Same values.
  actor_critic_call: auto
  deactivate_vmap: false         # vmap over the critic ensemble (the fast path for SAC-N)
  # precision of the critic evaluations on the actor term's [points, batch] rows: null (the critics'
  # dtype, exact; the default), bfloat16 / float16 (autocast), or auto (bfloat16 where the device runs
  # it natively, else null). Exact by default because on a trained Hopper critic bf16 added an
  # actor-gradient error 0.6-8x the 16..1024-point QMC estimator's own (fp16: 0.19-1.3x);
  # benchmarks/precision_accuracy.py, docs/results/update_cost.md.
  actor_critic_dtype: null
  # rows per chunk of that evaluation: auto (CPU: 8192 exact, 16384 bf16/fp16; one chunk elsewhere), null or an int
  actor_chunk_rows: auto

compile:              # torch.compile of the loss (scope loss) or of the whole update: see conf/online/online.yaml
  compile: false
  scope: loss
  compile_mode: default
  backend: inductor

eval:
  interval_updates: 10_000       # deterministic rollouts every this many updates (0: only at the end)
  episodes: 5
  final_episodes: 10             # the paper's Table 1 used 100
  # envs stepped side by side, one policy call on all per step (as conf/online/online.yaml); 1: one env,
  # episode after episode (the CPU studies' setting)
  num_envs: ${eval.episodes}
  max_steps: 1000
  # true: an mp4 of each evaluation's first episode, <run dir>/videos/eval_<updates>.mp4 (the same
  # returns; needs pip install -e ".[video]" and, headless, EGL: Debian/Ubuntu libegl1)
  video: false

checkpoint:
  interval_updates: 50_000       # 0: only at the end and on SIGTERM / Ctrl-C
  keep: 2

logger:
  backend: csv                   # csv, tensorboard, wandb, none
  project: torchrl-atq
  wandb_mode: online
  log_interval_updates: 1000

hydra:
  callbacks:
    forward_stop_to_workers:  # joblib_local: a SIGTERM to the launcher reaches its runs
      _target_: torchrl_atq.recipes.run.sweep_signals.ForwardStopToWorkers
  run:
    dir: runs/offline/${dataset.name}/${algo.name}-${estimator.kind}/frac${dataset.fraction}/seed${seed}/${now:%Y%m%d-%H%M%S}
  sweep:
    dir: runs/offline/multirun/${now:%Y%m%d-%H%M%S}
    subdir: ${dataset.name}_${algo.name}-${estimator.kind}_frac${dataset.fraction}_seed${seed}_${hydra.job.num}
  job:
    chdir: false
