# @package _global_
# Fig. 2 (and Fig. 6, points per update, from the same runs): ATQ vs SAC on six MuJoCo tasks,
# 3 seeds, 1M frames each, paper settings (Table 2: M=10, beta per task). 36 runs: use -m and a
# parallel launcher, e.g.
#   python sota_scripts/atq_sac_online.py -m experiment=fig2 hydra/launcher=slurm
# (The paper's Fig. 2 also has PPO, DDPG, RPO and TD3; this project does not re-implement them.)
hydra:
  sweeper:
    params:
      env: hopper,halfcheetah,ant,walker2d,humanoidstandup,humanoid
      estimator: atq,sac
      seed: 0,1,2
