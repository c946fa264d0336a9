"""Plumbing shared by the recipe scripts (``sota_scripts/atq_sac_*.py``); not part of the core API.

One job per module, in three folders by concern and four modules at the top:

* :mod:`~torchrl_atq.recipes.run` (a run's lifecycle):
  :mod:`~torchrl_atq.recipes.run.run_context` (a run's directory and files: config, checkpoints and
  resume, logger, evaluations, summary, the closing message),
  :mod:`~torchrl_atq.recipes.run.run_state` (a run's counters, clock and evaluations, checkpointed;
  seeding, the run directory and the exit status, shared by the online and offline scripts),
  :mod:`~torchrl_atq.recipes.run.relaunch` (what launching again in a run directory does),
  :mod:`~torchrl_atq.recipes.run.checkpoint` (atomic checkpoints of anything with a state, their
  manifests, RNG states), :mod:`~torchrl_atq.recipes.run.signals` (SIGTERM / preemption / Ctrl-C
  handling, the hand-over to submitit's requeue), :mod:`~torchrl_atq.recipes.run.sweep_signals`
  (stopping a joblib sweep), :mod:`~torchrl_atq.recipes.run.provenance` (the code's git commit),
  :mod:`~torchrl_atq.recipes.run.logging` (TorchRL loggers, metric averages and the progress bar),
  :mod:`~torchrl_atq.recipes.run.resources` (what a run needs against what it has: memory and disk
  for the replay buffer, free space before a checkpoint or a record, and the faults that stop it) and
  :mod:`~torchrl_atq.recipes.run.finite` (the check that stops a run at its first non-finite loss
  term, gradient norm, action or reward).
* :mod:`~torchrl_atq.recipes.data` (offline data):
  :mod:`~torchrl_atq.recipes.data.transitions` (the transition layout and its checks),
  :mod:`~torchrl_atq.recipes.data.readers` (D4RL-format HDF5, Minari, D4RL through TorchRL),
  :mod:`~torchrl_atq.recipes.data.writers` (HDF5 and Minari writers for ``make_dataset.py``),
  :mod:`~torchrl_atq.recipes.data.scores` (D4RL reference returns, normalized scores),
  :mod:`~torchrl_atq.recipes.data.rollouts` (policy rollouts and replay-buffer rows for those files)
  and :mod:`~torchrl_atq.recipes.data.replay` (episode fractions, the replay buffer).
* :mod:`~torchrl_atq.recipes.training` (what a run trains and evaluates):
  :mod:`~torchrl_atq.recipes.training.models` (SAC actor / critic factories and the ATQ loss
  factory), :mod:`~torchrl_atq.recipes.training.update` (the one gradient update step and its
  CUDA-graph wrapper), :mod:`~torchrl_atq.recipes.training.envs` (Gymnasium MuJoCo envs with the
  recipe's transforms) and :mod:`~torchrl_atq.recipes.training.evaluation` (deterministic evaluation
  rollouts).
* :mod:`~torchrl_atq.recipes.algorithms`: the recipes' algorithms, one module each (``algo=<name>``).
* :mod:`~torchrl_atq.recipes.config`: validation of the Hydra configs, before anything is built.
* :mod:`~torchrl_atq.recipes.factories`: the pieces of a run built from its config (models, loss,
  scheduler, update step, replay buffer, collector, logger, the algorithm's settings and its label),
  as TorchRL's sota ``utils.py`` do. It is the one layer, with the config checks and the run's
  lifecycle (:mod:`~torchrl_atq.recipes.run`), that reads the Hydra config: ``training``,
  ``algorithms`` and ``data`` take plain settings.
* :mod:`~torchrl_atq.recipes.offline`: the offline config (checks, the dataset it names).
* :mod:`~torchrl_atq.recipes.trained_models`: the loss, the actor or the evaluation policy of a
  recipe checkpoint, rebuilt from its recorded settings (behaviour policies, trained critics for the
  benchmarks).

The core modules (``torchrl_atq.qmc`` ... ``torchrl_atq.loss``) never import from here.
"""
