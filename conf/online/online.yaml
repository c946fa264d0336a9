# Online ATQ-SAC on Gymnasium MuJoCo (sota_scripts/atq_sac_online.py).
# Defaults: the paper's HalfCheetah run (Table 2: M=10, beta=0.00015; 1M frames, batch 256, lr 3e-4).
# Every key can be overridden on the command line, e.g.
#   python sota_scripts/atq_sac_online.py env=hopper estimator=sac seed=1
#   python sota_scripts/atq_sac_online.py experiment=quickstart
#   python sota_scripts/atq_sac_online.py algo=td3 estimator=sac      # or ddpg, ppo, rpo: Figure 2's baselines
# The algorithm group (conf/online/algo/*.yaml; torchrl_atq/recipes/algorithms/): sac (the default) is the SAC family,
# whose critic loss is the loss group's and whose actor term is the estimator group's (estimator=atq: ATQ-SAC);
# td3 / ddpg / ppo / rpo are TorchRL's TD3Loss / DDPGLoss / ClipPPOLoss with their published settings.
defaults:
  - env: halfcheetah
  - estimator: atq
  - _self_
  - loss: sac                    # sac | crossq | tqc (conf/online/loss/*.yaml: each loss's published settings)
  - algo: sac                    # sac | td3 | ddpg | ppo | rpo
  - experiment: null

seed: 0
# the run's name in run dirs and sweep subdirs: the estimator for the SAC family, the algorithm's name
# otherwise (conf/online/algo/*.yaml set it); naming only, so a resumed run may change it
run_label: ${estimator.kind}
device: null          # null/auto: CUDA when available, else CPU
num_threads: 1        # torch.set_num_threads on CPU (1 was fastest on a loaded 2-core machine); null leaves torch's default
resume: null          # path of a checkpoint dir, a checkpoints/ dir or a run dir: continue that run
restart: false        # true: start over in a run dir that holds a run (its records are moved to <run dir>/.restarted/<time>/)
progress_bar: true

collector:
  total_frames: 1_000_000
  init_random_frames: 25_000     # uniform random actions before the first update
  frames_per_batch: 1000
  num_workers: 1                 # > 1: MultiSyncCollector with one env per worker process
  # envs stepped side by side in each worker, one policy call on all per step (TorchRL's GymWrapper over
  # Gymnasium's SyncVectorEnv): 1.35 -> 0.75 ms per collected HalfCheetah frame with 4 on the 2-core EPYC.
  # > 1 changes the run: k episodes at a time, eq. 11 fed by whichever finishes last. The presets keep 1.
  num_envs: 1
  max_episode_steps: 1000

replay_buffer:
  size: 1_000_000
  storage: tensor                # tensor (RAM) or memmap (disk, under scratch_dir)
  scratch_dir: null

optim:
  utd_ratio: 1.0                 # gradient updates per collected frame
  batch_size: 256
  lr: 3.0e-4
  weight_decay: 0.0
  adam_eps: 1.0e-8
  adam_betas: [0.9, 0.999]       # CrossQ: [0.5, 0.999]
  gamma: 0.99
  target_update_polyak: 0.995
  alpha_init: 1.0
  alpha_lr: null                 # learning rate of log(alpha); null: optim.lr
  max_grad_norm: null            # gradient clipping of each optimizer's params; null: off

network:
  num_cells: 256
  depth: 2
  activation: relu
  num_qvalue_nets: 2
  scale_lb: 1.0e-4

loss:
  # the SAC-family loss (set by the loss group): sac (ATQSACLoss), crossq (ATQCrossQLoss), tqc (ATQTQCLoss)
  name: sac
  critic_num_cells: null         # critic width; null: network.num_cells (CrossQ: wider critics)
  batch_renorm_momentum: null    # crossq: BatchRenorm1d momentum of the critics
  policy_delay: 1                # crossq: actor and alpha updated every policy_delay-th update
  num_quantiles: null            # tqc: quantiles per critic
  top_quantiles_to_drop_per_net: null   # tqc: quantiles each critic drops from the Bellman target
  # how ATQ's actor term calls the critics on the [points, batch] rows: auto (ATQSACLoss's rule: one
  # call per critic on the CPU or for <= 4 critics, vmap otherwise), vmap or loop. Same values.
  actor_critic_call: auto
  deactivate_vmap: false         # SACLoss's switch: loop instead of vmap everywhere in the loss
  # precision of the critic evaluations on the actor term's [points, batch] rows: null (the critics'
  # dtype, exact; the default), bfloat16 / float16 (autocast), or auto (bfloat16 where the device runs
  # it natively, else null). Exact by default because on a trained Hopper critic bf16 added an
  # actor-gradient error 0.6-8x the 16..1024-point QMC estimator's own (fp16: 0.19-1.3x);
  # benchmarks/precision_accuracy.py, docs/results/update_cost.md.
  actor_critic_dtype: null
  # rows per chunk of that evaluation: auto (CPU: 8192 exact, 16384 bf16/fp16; one chunk elsewhere), null or an int
  actor_chunk_rows: auto

eval:
  interval_frames: 10_000        # 0: no evaluation during training (one at the end)
  episodes: 10
  # envs stepped side by side, one policy call on all per step (episode j in copy j % num_envs, copy i
  # seeded seed + 10000 + i): on the 2-core EPYC 0.70 -> 0.22 ms per HalfCheetah step with 5 copies. 1:
  # one env, episode after episode (the returns of a TorchRL rollout, bit for bit; the CPU studies' setting)
  num_envs: ${eval.episodes}
  # true: an mp4 of each evaluation's first episode, <run dir>/videos/eval_<frames>.mp4 (the same
  # returns; needs pip install -e ".[video]" and, headless, EGL: Debian/Ubuntu libegl1)
  video: false

checkpoint:
  interval_frames: 50_000        # 0: only at the end and on SIGTERM / Ctrl-C
  keep: 2

logger:
  backend: csv                   # csv, tensorboard, wandb, none
  project: torchrl-atq
  wandb_mode: online
  log_interval_frames: 1000      # training scalars are averaged over this many frames

compile:
  # torch.compile. scope: loss (the loss's forward, whose backward is compiled with it) or update (the
  # whole step). On the CPU at 64x64 the loss scope halved SAC's update after 35-55 s of compiling;
  # ATQ's two-level term recompiles per point count and did not gain (docs/performance.md)
  compile: false
  scope: loss
  compile_mode: default
  backend: inductor              # eager: graph capture only (what the tests use)
  cudagraphs: false              # CUDA graphs: only with fixed shapes (sac, or qmc/mc with a fixed base level)

hydra:
  callbacks:
    forward_stop_to_workers:  # joblib_local: a SIGTERM to the launcher reaches its runs
      _target_: torchrl_atq.recipes.run.sweep_signals.ForwardStopToWorkers
  run:
    dir: runs/${env.name}/${run_label}/seed${seed}/${now:%Y%m%d-%H%M%S}
  sweep:
    dir: runs/multirun/${now:%Y%m%d-%H%M%S}
    subdir: ${env.name}_${run_label}_seed${seed}_${hydra.job.num}
  job:
    chdir: false
