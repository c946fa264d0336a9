"""A run's lifecycle: its directory, state and records, from the launch to the exit status.

* :mod:`~torchrl_atq.recipes.run.run_context`: a run's directory and files (config, checkpoints and
  resume, logger, evaluations, summary, the closing message).
* :mod:`~torchrl_atq.recipes.run.run_state`: a run's counters, clock and evaluations (checkpointed),
  seeding, the run directory and the exit status, shared by the online and offline scripts.
* :mod:`~torchrl_atq.recipes.run.loop`: the schedule of a run both recipes share (log, stop, evaluation,
  checkpoint after each step; a resumed run's owed work; the final evaluation and the summary).
* :mod:`~torchrl_atq.recipes.run.relaunch`: what launching a recipe again in a run directory that
  already holds a run does (continue, finished, refused), and the run dir's lock.
* :mod:`~torchrl_atq.recipes.run.checkpoint`: atomic checkpoints of anything with a state, their
  manifests, RNG states.
* :mod:`~torchrl_atq.recipes.run.signals`: SIGTERM, the preemption signal and Ctrl-C turned into a
  stop the training loop polls, and the hand-over to submitit's requeue.
* :mod:`~torchrl_atq.recipes.run.sweep_signals`: stopping a joblib sweep: the launcher passes the
  stop on to its workers and waits for their checkpoints.
* :mod:`~torchrl_atq.recipes.run.provenance`: the git commit of the code a run was made with.
* :mod:`~torchrl_atq.recipes.run.logging`: TorchRL loggers, metric averages and the progress bar.
* :mod:`~torchrl_atq.recipes.run.resources`: what a run needs against what it has (memory and disk
  for the replay buffer, free space before a checkpoint or a record), and the faults that stop it.
* :mod:`~torchrl_atq.recipes.run.finite`: the check that stops a run at its first non-finite loss
  term, gradient norm, action or reward.
"""
