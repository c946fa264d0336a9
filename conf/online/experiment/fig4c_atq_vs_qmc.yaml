# @package _global_
# Fig. 4c/4d: ATQ vs plain QMC with 256 points (estimator/qmc.yaml: base_level 8) on HalfCheetah-v5,
# M=10, 3 seeds. Fig. 4d (points per update) comes from the same runs (plot.py). Use -m.
defaults:
  - override /env: halfcheetah
hydra:
  sweeper:
    params:
      estimator: atq,qmc
      seed: 0,1,2
