# @package _global_
# Fig. 4b: ATQ vs the stochastic level only (no base level) on HalfCheetah-v5, M=10, 3 seeds. Use -m.
defaults:
  - override /env: halfcheetah
hydra:
  sweeper:
    params:
      estimator: atq,stochastic_qmc
      seed: 0,1,2
