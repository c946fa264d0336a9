"""The schedule of one recipe run, shared by the online and the offline recipe: after each step the
log, the stop, the evaluation and the checkpoint that are due; the work a resumed run still owes;
the final evaluation, the last checkpoint and the summary.

A recipe says what one step is (online: a collected batch and its gradient updates, counted in
frames; offline: one gradient update) and how it logs and evaluates; :class:`RunLoop` says when.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from .logging import ProgressBar, RunEstimate
from .run_context import RunContext
from .signals import GracefulInterrupt

__all__ = ["Interval", "RunLoop"]


class Interval:
    """Frames and updates since the last log row, and their rates per second.

    Examples:
        >>> interval = Interval()
        >>> interval.frames, interval.updates = 200, 100
        >>> sorted(interval.rates())
        ['train/frames_per_s', 'train/updates_per_s']
        >>> interval.frames, interval.updates
        (0, 0)
    """

    def __init__(self) -> None:
        self.t0, self.frames, self.updates = time.perf_counter(), 0, 0

    def rates(self) -> dict:
        """``train/frames_per_s`` and ``train/updates_per_s`` since the last call (or creation); restarts."""
        dt = max(time.perf_counter() - self.t0, 1e-9)
        out = {"train/frames_per_s": self.frames / dt, "train/updates_per_s": self.updates / dt}
        self.t0, self.frames, self.updates = time.perf_counter(), 0, 0
        return out


class RunLoop:
    """When a recipe run logs, stops, evaluates and checkpoints, in one order for both recipes.

    :meth:`run` drives the recipe's steps; after each one, in this order:

    1. the time-left estimate (:class:`~torchrl_atq.recipes.run.logging.RunEstimate`), once it is known;
    2. ``log()``, every ``log_interval`` steps, at the last step and at a stop (the averages of a
       part-interval are not lost);
    3. a stop (SIGTERM, the preemption signal, a first Ctrl-C: :class:`GracefulInterrupt`) ends the
       loop here, before the evaluation this step may be due; the resumed run does that evaluation first;
    4. ``evaluate()``, every ``eval_interval`` steps before the last (the last step's is the final one);
    5. a checkpoint, every ``checkpoint_interval`` steps before the last.

    A step may itself notice a stop and leave work owed (the online recipe's updates of a batch): a
    resumed run first calls ``owed()``, then the evaluation its last step was due. After the loop:
    ``owed()`` again (a run resumed at its end), then, unless stopped, ``final_evaluate()``, then the last
    checkpoint. :meth:`finish` closes the run's pieces and writes the summary.

    Args:
        run: the run's :class:`~torchrl_atq.recipes.run.run_context.RunContext` (its state counts the steps
            in its unit: frames or updates).
        total: the run's length in steps.
        log_interval, eval_interval, checkpoint_interval: steps between two log rows, evaluations and
            checkpoints (0: never, but for the last step's log row, the final evaluation and the last
            checkpoint).
        work: what a step's cost holds, for the time-left estimate's line (``"updates"``, ``"collection and
            updates"``); ``None``: no estimate.
        bar: the progress bar the estimate is written to.
        close: what to close when the run ends or a fault stops it (``None`` entries skipped): the
            progress bar, the envs, the collector.

    Attributes:
        eta (RunEstimate or None): the time-left estimate, built from ``total``, the run's unit and
            ``eval_interval`` and marked after each step; the recipe's evaluations and checkpoints run
            inside ``eta.excluded(...)`` so they are not charged to the steps.
        stop (GracefulInterrupt): polled by the recipe's steps (``loop.stop.requested``) while :meth:`run` runs.
        interrupted (str or None): the signal that stopped the run, after :meth:`run`.
        checkpoint (Path or None): the last checkpoint, after :meth:`run`.

    Examples:
        A run of 6 steps that evaluates every 2 and logs every 3, in a temporary run dir:

        >>> import shutil, tempfile
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.create({"device": "cpu", "num_threads": 1, "seed": 0, "resume": None,
        ...     "checkpoint": {"keep": 1}, "logger": {"backend": "none"}})
        >>> run_dir = tempfile.mkdtemp()
        >>> run = RunContext(cfg, run_dir, unit="updates")
        >>> run.restore({}, metadata={}, total=6, total_key="optim.num_updates")
        >>> events = []
        >>> def steps():
        ...     for _ in range(6):
        ...         run.state.updates += 1
        ...         yield
        >>> def evaluate(tag="eval"):
        ...     events.append(f"{tag}@{run.state.updates}")
        ...     run.record_eval({"return": 0.0})
        >>> loop = RunLoop(run, total=6, log_interval=3, eval_interval=2, checkpoint_interval=0)
        >>> loop.run(steps(), log=lambda: events.append(f"log@{run.state.updates}"), evaluate=evaluate,
        ...          final_evaluate=lambda: evaluate("final"))
        >>> events
        ['eval@2', 'log@3', 'eval@4', 'log@6', 'final@6']
        >>> loop.interrupted, loop.checkpoint.name
        (None, 'step_000000000006')
        >>> loop.finish({})["finished"]
        True
        >>> shutil.rmtree(run_dir)
    """

    def __init__(
        self,
        run: RunContext,
        *,
        total: int,
        log_interval: int,
        eval_interval: int,
        checkpoint_interval: int,
        work: str | None = None,
        bar: ProgressBar | None = None,
        close: Iterable[Callable[[], Any] | None] = (),
    ) -> None:
        self.run_context, self.state = run, run.state
        self.total = int(total)
        self.log_interval, self.eval_interval = int(log_interval or 0), int(eval_interval or 0)
        self.checkpoint_interval = int(checkpoint_interval or 0)
        self.eta = (
            None
            if work is None
            else RunEstimate(
                self.total, self.state.unit, work=work, eval_interval=self.eval_interval, updates=self.state.updates
            )
        )
        self.bar = bar
        self.close = tuple(fn for fn in close if fn is not None)
        self.stop = GracefulInterrupt()
        self.interrupted: str | None = None
        self.checkpoint: Path | None = None

    def _stopped(self) -> str | None:
        return self.stop.signal_name if self.stop.requested else None

    def _due(self, last: int, interval: int) -> bool:
        return self.state.step < self.total and self.state.due(last, interval)

    def _save(self) -> Path:
        if self.eta is None:
            return self.run_context.save_checkpoint()
        with self.eta.excluded():
            return self.run_context.save_checkpoint()

    def run(
        self,
        steps: Iterable[Any],
        *,
        log: Callable[[], Any],
        evaluate: Callable[[], Any],
        final_evaluate: Callable[[], Any],
        owed: Callable[[], Any] | None = None,
    ) -> None:
        """Drive ``steps`` (an iterable the recipe advances its state in, one item a step) to the run's end
        or a stop, with the schedule above; sets :attr:`interrupted` and :attr:`checkpoint`. A fault
        (:class:`~torchrl_atq.recipes.run.resources.RunFault`: a full disk, a diverged update) closes the
        run's pieces, cuts the records back to the last checkpoint and goes on to the recipe's exit."""
        state, stop = self.state, self.stop
        with self.run_context.stop_on_faults(*self.close), stop:
            if 0 < state.step < self.total:  # resumed mid-run: what the last session's last step still owed
                if owed is not None:
                    owed()
                if not stop.requested and state.due(state.last_eval, self.eval_interval):
                    evaluate()
            for _ in () if stop.requested else steps:
                if self.eta is not None:
                    estimate = self.eta.mark(state.step, state.updates, last_eval=state.last_eval)
                    if estimate is not None and self.bar is not None:
                        self.bar.write(estimate)
                if state.due(state.last_log, self.log_interval) or state.step >= self.total or stop.requested:
                    log()
                    state.last_log = state.step
                if stop.requested:
                    break
                if self._due(state.last_eval, self.eval_interval):
                    evaluate()
                if self._due(state.last_ckpt, self.checkpoint_interval):
                    self._save()
            if owed is not None and not stop.requested:  # a run resumed at its end, stopped in its last step
                owed()
            self.interrupted = self._stopped()
            if self.interrupted is None:
                final_evaluate()
            self.checkpoint = self._save()

    def finish(self, summary: Mapping[str, Any], *, done: str | None = None) -> dict:
        """Close the run's pieces, then write ``summary.json`` with the run's status and counters
        (:meth:`~torchrl_atq.recipes.run.run_context.RunContext.finish`) and print ``done`` or how to
        continue. Returns the summary."""
        for fn in self.close:
            fn()
        return self.run_context.finish(summary, interrupted=self.interrupted, checkpoint=self.checkpoint, done=done)
