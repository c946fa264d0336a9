"""What a run trains and evaluates: the models, the losses, the update step, the envs.

* :mod:`~torchrl_atq.recipes.training.models`: SAC actor / critic factories and the ATQ loss factory.
* :mod:`~torchrl_atq.recipes.training.update`: the one gradient update step (and its CUDA-graph
  wrapper).
* :mod:`~torchrl_atq.recipes.training.envs`: Gymnasium MuJoCo envs with the recipe's transforms.
* :mod:`~torchrl_atq.recipes.training.evaluation`: deterministic evaluation rollouts.

The modules here take plain settings (dicts, numbers, strings), never the Hydra config:
:mod:`~torchrl_atq.recipes.factories` reads the config and passes them on.
"""
