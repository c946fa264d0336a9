"""Offline data: reading, checking, writing and replaying datasets of transitions.

* :mod:`~torchrl_atq.recipes.data.transitions`: the transition layout and its checks.
* :mod:`~torchrl_atq.recipes.data.readers`: D4RL-format HDF5, Minari, D4RL through TorchRL.
* :mod:`~torchrl_atq.recipes.data.writers`: HDF5 and Minari writers for ``make_dataset.py``.
* :mod:`~torchrl_atq.recipes.data.scores`: D4RL reference returns, normalized scores.
* :mod:`~torchrl_atq.recipes.data.rollouts`: policy rollouts and replay-buffer rows for those files.
* :mod:`~torchrl_atq.recipes.data.replay`: episode fractions, the replay buffer.
"""
