"""What a run trains and evaluates: the models, the losses, the update step, the envs.

* :mod:`~torchrl_atq.recipes.training.models`: SAC actor / critic factories and the ATQ loss factory.
* :mod:`~torchrl_atq.recipes.training.update`: the one gradient update step (and its CUDA-graph
  wrapper).
* :mod:`~torchrl_atq.recipes.training.baselines`: the offline baselines through TorchRL's CQLLoss,
  IQLLoss and BCLoss (``algo=cql|iql|bc``).
* :mod:`~torchrl_atq.recipes.training.envs`: Gymnasium MuJoCo envs with the recipe's transforms.
* :mod:`~torchrl_atq.recipes.training.evaluation`: deterministic evaluation rollouts.
"""
