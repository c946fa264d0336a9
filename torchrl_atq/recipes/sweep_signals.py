"""Stopping a ``joblib_local`` sweep by a signal to its launcher stops its runs the way a signal to a
run does: each checkpoints at the next update and exits.

Hydra's joblib launcher runs the jobs in loky worker processes. A SIGTERM sent to the launcher alone
(``kill <launcher pid>``, a process manager) ends the launcher only, and its workers, orphaned, train on
with nobody waiting for them. :class:`ForwardStopToWorkers`, a Hydra callback the recipes' configs
install, passes SIGTERM and SIGUSR2 from the launcher on to its workers instead. The launcher ends when
the first of them has returned, and loky then ends the others: a run whose checkpoint was not written
by then continues from its previous one. Other launchers are left alone: the basic launcher runs the
jobs in its own process, and submitit's launchers have their own signal handling (a signal to a
submitit job requeues it).

Examples:
    >>> import os
    >>> worker_pids(os.getpid())  # this process has no loky workers
    []
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

__all__ = ["ForwardStopToWorkers", "child_pids", "worker_pids"]

#: the signals passed on: a stop (SIGTERM) and SLURM's warning before a time limit (SIGUSR2)
FORWARDED = (signal.SIGTERM, signal.SIGUSR2)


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


class ForwardStopToWorkers(Callback):
    """Hydra callback: in a multirun with the joblib launcher, SIGTERM and SIGUSR2 sent to the launcher
    are passed on to its worker processes, where the runs checkpoint and exit (status 75). A signal that
    finds no worker ends the launcher as before. A no-op with any other launcher.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cb = ForwardStopToWorkers()
        >>> cb.on_multirun_start(OmegaConf.create({"hydra": {"launcher": {"_target_": "basic"}}}))
        >>> cb.installed
        False
    """

    def __init__(self) -> None:
        self.installed = False

    def on_multirun_start(self, config: DictConfig, **kwargs) -> None:
        target = str(OmegaConf.select(config, "hydra.launcher._target_", default="") or "")
        if "joblib" not in target.lower():
            return
        for sig in FORWARDED:
            signal.signal(sig, self._forward)
        self.installed = True

    @staticmethod
    def _forward(signum, frame) -> None:
        workers = worker_pids(os.getpid())
        for pid in workers:
            try:
                os.kill(pid, signum)
            except ProcessLookupError:
                pass
        if not workers:  # between jobs or before the first: stop the launcher itself, as without us
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
