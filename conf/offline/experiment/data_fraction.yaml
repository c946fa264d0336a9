# @package _global_
# Table 1 (Sec. 5.4): ATQ vs SAC-N on 10/30/50% of halfcheetah-medium (whole episodes, chosen by
# seed), normalized score after training. 18 runs: use -m and a parallel launcher, e.g.
#   python sota_scripts/atq_sac_offline.py -m experiment=data_fraction hydra/launcher=slurm
# Local file instead of the D4RL download: add dataset=local_halfcheetah_medium.
eval:
  final_episodes: 100    # Table 1: average over 100 evaluation rollouts after training
hydra:
  sweeper:
    params:
      dataset.fraction: 0.1,0.3,0.5
      algo: atq,sac_n
      seed: 0,1,2
