# @package _global_
# ATQ on the SAC-N backbone (the paper's offline method): N critics, min over the ensemble, the
# two-level actor term of estimator=atq (any estimator kind works here: the SAC-N family).
defaults:
  - override /estimator: atq
algo:
  name: atq
