"""A run's stop signals: the scheduler's stop and preemption signals, the handler the training loop polls,
and the hand-over to submitit's requeue after the stop's checkpoint.
"""

from __future__ import annotations

import os
import signal

__all__ = ["GracefulInterrupt", "hand_over_to_requeue", "preempt_signal", "requeue_signals", "stop_signals"]


def preempt_signal() -> signal.Signals:
    """The signal a scheduler sends before a time limit or a preemption: submitit's
    ``SUBMITIT_PREEMPT_SIGNAL`` (default ``USR2``, the one SLURM sends with ``--signal=USR2@<delay>``)."""
    name = os.environ.get("SUBMITIT_PREEMPT_SIGNAL", "USR2")
    sig = getattr(signal, name if name.startswith("SIG") else f"SIG{name}", None)
    if not isinstance(sig, signal.Signals):
        raise ValueError(f"SUBMITIT_PREEMPT_SIGNAL={name!r} is not a signal name (e.g. USR2, USR1).")
    return sig


def stop_signals() -> tuple[signal.Signals, ...]:
    """The scheduler's stop signals: SIGTERM (a preemption) and :func:`preempt_signal` (a time limit,
    or a preemption where SLURM sends it). A run stops on them (and on a first Ctrl-C), a job inside
    submitit is requeued after them, and a joblib sweep's launcher passes them on to its workers.

    Examples:
        >>> [s.name for s in stop_signals()]
        ['SIGTERM', 'SIGUSR2']
    """
    return tuple(dict.fromkeys((signal.SIGTERM, preempt_signal())))


def requeue_signals() -> tuple[str, ...]:
    """The names of :func:`stop_signals`: after them a job inside submitit is requeued."""
    return tuple(sig.name for sig in stop_signals())


def hand_over_to_requeue(signal_name: str | None) -> None:
    """After a run stopped by ``signal_name`` has checkpointed: if that was SIGTERM or the preemption
    signal and a Python handler for the preemption signal is installed (submitit's
    ``checkpoint_and_try_requeue`` inside a submitit job), call it: submitit then calls the launcher's
    ``checkpoint()`` (hydra-submitit-launcher: resubmit the same job), requeues the job and exits the
    process. Returns (doing nothing) anywhere else."""
    if signal_name not in requeue_signals():
        return
    sig = preempt_signal()
    handler = signal.getsignal(sig)
    if callable(handler):
        handler(sig, None)


class GracefulInterrupt:
    """Turns SIGTERM, the preemption signal (SIGUSR2, see :func:`preempt_signal`) and the first Ctrl-C
    (SIGINT) into a flag the training loop polls.

    Inside the ``with`` block, one of these signals sets :attr:`requested` (and :attr:`signal_name`);
    the loop then checkpoints at its next update boundary and stops. A second Ctrl-C raises
    ``KeyboardInterrupt`` at once. The previous handlers (inside a submitit job, submitit's own) are
    restored on exit, and :func:`hand_over_to_requeue` passes a SIGTERM or preemption stop on to
    submitit's requeue handler. A stop that a joblib sweep worker received before the block (kept by
    :class:`~torchrl_atq.recipes.run.sweep_signals.PendingStop`) counts as requested on entry. Only
    installed in the main thread (elsewhere it is a no-op flag).

    Examples:
        >>> import os, signal
        >>> with GracefulInterrupt() as stop:
        ...     os.kill(os.getpid(), signal.SIGTERM)
        ...     stop.requested, stop.signal_name
        (True, 'SIGTERM')
        >>> with GracefulInterrupt() as stop:
        ...     os.kill(os.getpid(), signal.SIGUSR2)
        ...     stop.signal_name
        'SIGUSR2'
    """

    def __init__(self) -> None:
        self.requested = False
        self.signal_name: str | None = None
        self._previous: dict = {}

    def _handler(self, signum, frame) -> None:
        if signum == signal.SIGINT and self.requested:
            raise KeyboardInterrupt
        if not self.requested:  # the first stop names it (a Ctrl-C a sweep launcher passes on as SIGTERM)
            self.signal_name = signal.Signals(signum).name
        self.requested = True

    def __enter__(self) -> GracefulInterrupt:
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in dict.fromkeys((*stop_signals(), signal.SIGINT)):
                self._previous[sig] = signal.signal(sig, self._handler)
            for previous in self._previous.values():
                kept = getattr(previous, "signal_name", None)  # a sweep worker's PendingStop
                if kept is not None and not self.requested:
                    self.requested, self.signal_name = True, kept
                    previous.signal_name = None
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
