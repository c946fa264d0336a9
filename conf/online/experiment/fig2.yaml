# @package _global_
# Fig. 2 (and Fig. 6, points per update, from the ATQ and SAC runs): ATQ-SAC vs SAC, TD3, DDPG, PPO and RPO on
# six MuJoCo tasks, 3 seeds, 1M frames each, the paper's settings (Table 2: M=10, beta per task from conf/shared/env).
# 6 tasks x 6 arms x 3 seeds = 108 runs, one SLURM array (docs/online.md, "Run on a cluster"):
#   python sota_scripts/atq_sac_online.py -m experiment=fig2 hydra/launcher=slurm hydra.sweep.dir=runs/fig2
# The grid is not a product of algo and estimator, so it sweeps the arm group (conf/online/arm/*.yaml), each arm one
# (algo, estimator) pair: sac = algo=sac estimator=sac, atq = algo=sac estimator=atq, and td3, ddpg, ppo, rpo
# = that algorithm with no estimator. Each algorithm's own settings are its conf/online/algo file's: TD3 and DDPG run
# at the recipe's sizes (256x256, batch 256, 25k random frames, as SAC); PPO and RPO at theirs (64x64 tanh,
# 2048-frame batches: their run ends at the last whole batch, 999,424 frames, and is evaluated at the first
# batch end eval.interval_frames after the last evaluation: 10240, 20480, ..., 993,280, then at 999,424).
# A part of the grid: arm=atq,sac (the paper's ATQ vs SAC: 36 runs), or arm=td3,ddpg,ppo,rpo with its own
# hydra.launcher.timeout_min (their time per job: docs/online.md). One run: experiment=fig2 arm=td3 env=hopper.
defaults:
  - /arm: atq            # a single run's arm; the sweep below runs all six

hydra:
  sweeper:
    params:
      env: hopper,halfcheetah,ant,walker2d,humanoidstandup,humanoid
      arm: sac,atq,td3,ddpg,ppo,rpo
      seed: 0,1,2
  sweep:
    # one dir per job, named by its group choices (study.py resume names a never-started job's dir the same way)
    subdir: ${hydra:runtime.choices.env}_${hydra:runtime.choices.arm}_seed${seed}
