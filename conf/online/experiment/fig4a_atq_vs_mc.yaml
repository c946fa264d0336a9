# @package _global_
# Fig. 4a: ATQ vs adaptive two-level MC (eq. 12) on HalfCheetah-v5, M=10, 3 seeds. Use -m.
defaults:
  - override /env: halfcheetah
hydra:
  sweeper:
    params:
      estimator: atq,atq_mc
      seed: 0,1,2
