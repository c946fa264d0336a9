"""Stopping a ``joblib_local`` sweep by a signal to its launcher stops its runs the way a signal to a
run does: each running job checkpoints at its next update and returns, the jobs not yet started do
not start, and the launcher waits for them all, then exits with status 75 (resumable).

Hydra's joblib launcher runs the jobs in loky worker processes. Left alone, a SIGTERM sent to the
launcher (``kill <launcher pid>``, a process manager) ends the launcher only, and its workers,
orphaned, train on with nobody waiting for them; a job that returns early (a stopped run exiting
with status 75) makes joblib end the others at once, before their checkpoints are written; a Ctrl-C
aborts the launcher's wait, and loky kills the workers. :class:`ForwardStopToWorkers`, a Hydra
callback the recipes' configs install, changes that:

* in the launcher, SIGTERM, the preemption signal (SIGUSR2, or ``SUBMITIT_PREEMPT_SIGNAL``: see
  :func:`~torchrl_atq.recipes.run.signals.preempt_signal`) and the first Ctrl-C (SIGINT) write a stop
  file in the sweep dir (:data:`STOP_FILE`) and are passed on to the workers that are running a job
  (a Ctrl-C as SIGTERM: a terminal has already sent SIGINT to the workers too, and a second SIGINT to
  a run aborts it); a second Ctrl-C aborts the launcher at once, as before;
* in a worker, a stop signal that arrives while no run is training is kept, not fatal: the next run
  in that process stops at its first update boundary (:class:`~torchrl_atq.recipes.run.signals.GracefulInterrupt`
  takes it over), and an idle worker is not killed (which loky would report as a broken pool);
* a stopped run returns from its job instead of exiting
  (:func:`~torchrl_atq.recipes.run.run_context.exit_if_interrupted`), a job that starts after the stop
  returns at once (:func:`sweep_stop_requested`), and the launcher exits with status 75 once all have
  returned, naming the runs left unfinished.

The same command launched again removes the stop file and continues every run (the relaunch rule of
:mod:`~torchrl_atq.recipes.run.relaunch`). Other launchers are left alone: the basic launcher runs the
jobs in its own process, and submitit's launchers have their own signal handling (a signal to a
submitit job requeues it).

Examples:
    >>> import os, signal
    >>> worker_pids(os.getpid())  # this process has no loky workers
    []
    >>> previous = signal.signal(signal.SIGUSR1, lambda signum, frame: None)
    >>> catches_signal(os.getpid(), signal.SIGUSR1)
    True
    >>> _ = signal.signal(signal.SIGUSR1, previous)
    >>> catches_signal(os.getpid(), signal.SIGUSR1)
    False
    >>> sweep_stop_requested()  # not a job of a joblib sweep
"""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from .run_state import EXIT_INTERRUPTED
from .signals import stop_signals

__all__ = [
    "STOP_FILE",
    "ForwardStopToWorkers",
    "PENDING_STOP",
    "PendingStop",
    "catches_signal",
    "child_pids",
    "joblib_sweep_dir",
    "sweep_stop_requested",
    "worker_pids",
]


#: written in the sweep dir when the launcher is told to stop; the jobs that start after it return at once
STOP_FILE = ".stop_requested"


def child_pids(parent: int, *, cmdline_has: bytes = b"") -> list[int]:
    """The pids of the processes whose parent is ``parent`` (from ``/proc``), only those whose command
    line contains ``cmdline_has`` if given."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            ppid = int(stat.read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (stat.parent / "cmdline").read_bytes().replace(b"\0", b" ") if cmdline_has else b""
        except (OSError, ValueError, IndexError):
            continue
        if ppid == parent and cmdline_has in cmdline:
            out.append(int(stat.parent.name))
    return sorted(out)


def worker_pids(parent: int) -> list[int]:
    """The pids of the loky worker processes (joblib's) whose parent is ``parent`` (loky's resource
    trackers are not workers)."""
    return child_pids(parent, cmdline_has=b"popen_loky")


def catches_signal(pid: int, signum: int) -> bool:
    """Whether process ``pid`` has a handler installed for ``signum`` (``SigCgt`` of ``/proc/<pid>/status``):
    a worker that has never run a job has none, and a signal would kill it."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) >> (int(signum) - 1) & 1)
    except (OSError, ValueError):
        pass
    return False


def joblib_sweep_dir() -> Path | None:
    """The sweep dir when this process runs a job of a Hydra multirun through the joblib launcher,
    else ``None``."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    if not HydraConfig.initialized():
        return None
    hydra_cfg = HydraConfig.get()
    if hydra_cfg.mode != RunMode.MULTIRUN or not _is_joblib(hydra_cfg.launcher):
        return None
    return Path(str(hydra_cfg.sweep.dir))


def sweep_stop_requested() -> str | None:
    """In a job of a joblib sweep whose launcher has been told to stop, the signal's name (the job
    should not start); else ``None``."""
    sweep_dir = joblib_sweep_dir()
    if sweep_dir is None or not (sweep_dir / STOP_FILE).is_file():
        return None
    try:
        return json.loads((sweep_dir / STOP_FILE).read_text()).get("signal", "a stop signal")
    except (OSError, ValueError):
        return "a stop signal"


def _is_joblib(launcher_cfg) -> bool:
    return "joblib" in str(OmegaConf.select(launcher_cfg, "_target_", default="") or "").lower()


class PendingStop:
    """A signal handler for a sweep worker while no run trains: it keeps the signal instead of dying.
    :class:`~torchrl_atq.recipes.run.signals.GracefulInterrupt` takes a kept stop over when the next
    run starts, so that run stops at its first update boundary.

    Examples:
        >>> import signal
        >>> pending = PendingStop()
        >>> pending(signal.SIGTERM, None)
        >>> pending.signal_name
        'SIGTERM'
    """

    def __init__(self) -> None:
        self.signal_name: str | None = None

    def __call__(self, signum, frame) -> None:
        self.signal_name = signal.Signals(signum).name


#: the handler a joblib worker keeps between runs (one per process)
PENDING_STOP = PendingStop()


class ForwardStopToWorkers(Callback):
    """Hydra callback: in a multirun with the joblib launcher, a stop sent to the launcher stops every
    running job with its checkpoint, starts no new one, and ends the launcher with status 75 once the
    jobs have returned (the module's description). A no-op with any other launcher.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cb = ForwardStopToWorkers()
        >>> cb.on_multirun_start(OmegaConf.create({"hydra": {"launcher": {"_target_": "basic"}}}))
        >>> cb.installed
        False
    """

    def __init__(self) -> None:
        self.installed = False
        self.stopped_by: str | None = None
        self._sweep_dir: Path | None = None
        self._started = 0.0
        self._previous: dict = {}

    # ---------------------------------------------------------------- the launcher's process
    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        if not _is_joblib(OmegaConf.select(config, "hydra.launcher")):
            return
        self._sweep_dir = Path(str(config.hydra.sweep.dir))
        (self._sweep_dir / STOP_FILE).unlink(missing_ok=True)  # launched again: the sweep goes on
        self._started = time.time()
        for sig in (*stop_signals(), signal.SIGINT):
            self._previous[sig] = signal.signal(sig, self._stop)
        self.installed = True

    def _stop(self, signum, frame) -> None:
        name = signal.Signals(signum).name
        if signum == signal.SIGINT and self.stopped_by == "SIGINT":  # a second Ctrl-C: abort now
            raise KeyboardInterrupt
        if self.stopped_by is None:
            self.stopped_by = name
            self._sweep_dir.mkdir(parents=True, exist_ok=True)
            (self._sweep_dir / STOP_FILE).write_text(json.dumps({"signal": name, "time": time.time()}))
            print(f"[sweep] {name}: the running jobs checkpoint and stop, no new job starts", flush=True)
        passed_on = signal.SIGTERM if signum == signal.SIGINT else signum
        for pid in worker_pids(os.getpid()):
            if catches_signal(pid, passed_on):  # a worker that never ran a job has nothing to stop
                try:
                    os.kill(pid, passed_on)
                except ProcessLookupError:
                    pass

    def on_multirun_end(self, config: DictConfig, **kwargs) -> None:
        if not self.installed:
            return
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
        unfinished = self._unfinished_runs()
        if self.stopped_by is None and not unfinished:
            return
        why = f"stopped by {self.stopped_by}" if self.stopped_by else "some runs were stopped"
        listed = "".join(f"\n  {run}" for run in unfinished)
        print(
            f"[sweep] {why}; unfinished runs (each continues from its checkpoint):{listed or ' none'}\n"
            "  Launch the same command again to continue the sweep (the jobs not started start then).",
            flush=True,
        )
        raise SystemExit(EXIT_INTERRUPTED)

    def _unfinished_runs(self) -> list[str]:
        out = []
        for path in sorted(self._sweep_dir.rglob("summary.json")) if self._sweep_dir.is_dir() else []:
            try:
                if path.stat().st_mtime >= self._started and not json.loads(path.read_text()).get("finished"):
                    out.append(str(path.parent))
            except (OSError, ValueError):
                continue
        return out

    # ---------------------------------------------------------------- a worker's process
    def on_job_start(self, config: DictConfig, **kwargs) -> None:
        if joblib_sweep_dir() is None:
            return
        for sig in (*stop_signals(), signal.SIGINT):
            signal.signal(sig, PENDING_STOP)
