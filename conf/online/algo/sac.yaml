# @package _global_
# The online recipe's SAC family (the default): the loss group picks the critic loss (loss=sac|crossq|tqc)
# and the estimator group the actor term (estimator=atq: the paper's ATQ-SAC; estimator=sac: TorchRL's SACLoss).
algo:
  name: sac
