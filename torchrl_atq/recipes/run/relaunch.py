"""What launching a recipe again in a run directory that already holds a run does.

The same command run twice in the same run dir (an up-arrow in a shell, a sweep launched again with
``hydra.sweep.dir=<its dir>``, a SLURM requeue of a submitit job) must never lose or mix records.
:func:`plan_launch` reads the run dir and says what the launch does:

* an empty dir (or one with only Hydra's ``.hydra/`` and job log): a new run;
* a run whose latest checkpoint is unfinished: it continues from that checkpoint, as ``resume=`` does;
* a finished run: a ``summary.json`` that says finished where no checkpoint was kept is left as it is
  (:attr:`LaunchPlan.finished`); a latest checkpoint at the run's total is found finished by
  :meth:`~torchrl_atq.recipes.run.run_context.RunContext.restore`, after checking it is this run's;
* records without a usable checkpoint (killed before its first checkpoint, a corrupt latest
  checkpoint): refused with :class:`RunDirError`, whose message names ``restart=true`` (and
  ``resume=<older checkpoint>`` where one exists). Nothing is appended to such a dir.

One process at a time: a run holds :data:`LOCK_FILE` in its run dir (:func:`lock_run_dir`, an
``flock`` the system drops when the process ends, however it ends), and a launch into a run dir that
another live process holds is refused before anything is read or written. Orphaned workers (a
``joblib_local`` launcher stopped alone leaves its workers training) or a second shell on the same
command can then never write into one run at the same time.

``restart=true`` starts over explicitly: the old records are moved to ``<run dir>/.restarted/<stamp>/``
(:func:`move_records_aside`), never deleted. Inside a submitit job, the requeue of the job that
restarted (same job id, recorded in ``.restarted/job_id``) continues its own run instead of
restarting again, so a requeued ``restart=true`` sweep does not start over at every requeue.

Examples:
    >>> import tempfile
    >>> root = Path(tempfile.mkdtemp())
    >>> plan_launch(root / "run").kind
    'new'
    >>> (root / "run").mkdir(); _ = (root / "run" / "evaluations.jsonl").write_text('{"return": 1.0}\\n')
    >>> plan_launch(root / "run")
    Traceback (most recent call last):
    ...
    torchrl_atq.recipes.run.relaunch.RunDirError: ... restart=true ...
    >>> plan = plan_launch(root / "run", restart=True)
    >>> plan.kind, plan.moved_to.parent.name, sorted(p.name for p in plan.moved_to.iterdir())
    ('new', '.restarted', ['evaluations.jsonl'])
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import socket
import time
from dataclasses import dataclass
from pathlib import Path

from torchrl_atq.recipes.run.checkpoint import CheckpointError, find_checkpoint, read_manifest

__all__ = [
    "LOCK_FILE",
    "lock_run_dir",
    "RESTARTED_DIR",
    "RUN_RECORDS",
    "LaunchPlan",
    "RunDirError",
    "current_job_id",
    "move_records_aside",
    "plan_launch",
    "read_summary",
]

#: what a recipe run writes into its run dir (Hydra's own ``.hydra/`` and ``<job>.log`` are not records)
RUN_RECORDS = ("config.yaml", "evaluations.jsonl", "summary.json", "logs", "checkpoints")
#: where ``restart=true`` moves the records of the run it replaces (under the run dir)
RESTARTED_DIR = ".restarted"
#: the file a running run holds locked in its run dir (holder: "pid <pid> on <host>"; not a record)
LOCK_FILE = ".lock"
_HELD_BY_THIS_PROCESS: dict = {}


class RunDirError(CheckpointError):
    """The run dir holds records that this launch can neither continue nor keep apart; the message
    says what is there and which flag starts over."""


@dataclass
class LaunchPlan:
    """What a launch in a run dir does.

    Attributes:
        kind: ``"new"`` (a new run), ``"continue"`` (from :attr:`checkpoint`) or ``"finished"``
            (committed records of a finished run without checkpoints: leave them as they are).
        checkpoint: the checkpoint to continue from.
        moved_to: where ``restart=true`` moved the old records (``None`` if nothing was moved).
    """

    kind: str
    checkpoint: Path | None = None
    moved_to: Path | None = None

    @property
    def finished(self) -> bool:
        return self.kind == "finished"


def lock_run_dir(run_dir: str | os.PathLike):
    """Take the run dir for this process: an exclusive, non-blocking ``flock`` on ``<run_dir>/.lock``,
    held while the returned file stays open (keep a reference; the system releases it when the process
    ends). Raises :class:`RunDirError` naming the holder if another live process holds it. Where the
    file system has no ``flock`` (some network mounts), returns ``None`` and the run goes on unlocked.

    Examples:
        >>> import subprocess, sys, tempfile
        >>> root = Path(tempfile.mkdtemp())
        >>> held = lock_run_dir(root)
        >>> lock_run_dir(root) is held  # this process may run there again
        True
        >>> other = "import fcntl, sys; fcntl.flock(open(sys.argv[1], 'a'), fcntl.LOCK_EX | fcntl.LOCK_NB)"
        >>> subprocess.run([sys.executable, "-c", other, str(root / LOCK_FILE)], capture_output=True).returncode
        1
        >>> held.close()  # what the end of the run does
        >>> subprocess.run([sys.executable, "-c", other, str(root / LOCK_FILE)]).returncode  # free again
        0
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    key = str(run_dir.resolve())
    if key in _HELD_BY_THIS_PROCESS and not _HELD_BY_THIS_PROCESS[key].closed:
        return _HELD_BY_THIS_PROCESS[key]  # runs one after another in one process (tests, notebooks)
    handle = open(run_dir / LOCK_FILE, "a+")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise RunDirError(
            f"{str(run_dir)!r} is in use: {holder} is running a run there. Nothing was read or written. "
            "Wait for it to end, or stop it (SIGTERM: it checkpoints at the next update), then launch again."
        ) from None
    except OSError:
        handle.close()
        return None
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()} on {socket.gethostname()}\n")
    handle.flush()
    _HELD_BY_THIS_PROCESS[key] = handle
    return handle


def current_job_id() -> str | None:
    """The submitit job id when this process runs inside a submitit job (``SUBMITIT_EXECUTOR`` is
    set: SLURM's job id, or the local controller's pid), which a requeue keeps; else ``None``."""
    if not os.environ.get("SUBMITIT_EXECUTOR"):
        return None
    try:
        import submitit
    except ImportError:
        return None
    return str(submitit.JobEnvironment().job_id)


def _records(run_dir: Path) -> list[str]:
    return [name for name in RUN_RECORDS if (run_dir / name).exists()]


def read_summary(run_dir: str | os.PathLike) -> dict | None:
    """The run's ``summary.json`` as a dict, or ``None`` if it is missing or unreadable."""
    run_dir = Path(run_dir)
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return summary if isinstance(summary, dict) else None


def move_records_aside(run_dir: str | os.PathLike, job_id: str | None = None) -> Path | None:
    """Move the run's records (:data:`RUN_RECORDS`) to ``<run_dir>/.restarted/<stamp>/`` and return
    that folder (``None`` if there was nothing to move). ``job_id`` (a submitit job's) is recorded so
    that the job's requeue continues the new run instead of restarting it again."""
    run_dir = Path(run_dir)
    names = _records(run_dir)
    if not names:
        return None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    dest = run_dir / RESTARTED_DIR / stamp
    n = 1
    while dest.exists():
        n += 1
        dest = run_dir / RESTARTED_DIR / f"{stamp}-{n}"
    dest.mkdir(parents=True)
    for name in names:
        shutil.move(str(run_dir / name), str(dest / name))
    if job_id is not None:
        (run_dir / RESTARTED_DIR / "job_id").write_text(job_id)
    return dest


def _restarted_by(run_dir: Path) -> str | None:
    try:
        return (run_dir / RESTARTED_DIR / "job_id").read_text().strip() or None
    except OSError:
        return None


def older_checkpoint_hint(run_dir: str | os.PathLike, latest: str | os.PathLike) -> str:
    """``" or continue from an older checkpoint with resume=<it>,"`` for the newest checkpoint of
    ``run_dir`` before ``latest`` whose manifest reads; ``""`` when there is none."""
    root = Path(run_dir) / "checkpoints"
    for d in sorted(root.glob("step_*"), reverse=True) if root.is_dir() else ():
        if d.is_dir() and d.name < Path(latest).name:
            try:
                read_manifest(d)
            except CheckpointError:
                continue
            return f" or continue from an older checkpoint with resume={d},"
    return ""


def plan_launch(run_dir: str | os.PathLike, *, restart: bool = False, job_id: str | None = None) -> LaunchPlan:
    """Decide what a launch without ``resume=`` does in ``run_dir`` (see the module's rule).

    Args:
        run_dir: the run directory the launch writes to.
        restart: ``restart=true``: move any records aside and start a new run (except in the requeue
            of the submitit job ``job_id`` that restarted this dir: that one continues).
        job_id: this process's submitit job id (:func:`current_job_id`).

    Raises:
        RunDirError: records but no usable checkpoint, without ``restart``.
    """
    run_dir = Path(run_dir)
    if restart and not (job_id is not None and _restarted_by(run_dir) == job_id):
        return LaunchPlan("new", moved_to=move_records_aside(run_dir, job_id))
    records = _records(run_dir)
    if not records:
        return LaunchPlan("new")
    ckpt_root = run_dir / "checkpoints"
    step_dirs = sorted(d for d in ckpt_root.glob("step_*") if d.is_dir()) if ckpt_root.is_dir() else []
    if not step_dirs:
        summary = read_summary(run_dir)
        if summary is not None and summary.get("finished") and not ckpt_root.exists():
            return LaunchPlan("finished")  # committed records of a finished run: no checkpoints kept
        raise RunDirError(
            f"{str(run_dir)!r} holds the records of a run ({', '.join(records)}) but no checkpoint to continue "
            "from (it was killed before its first checkpoint, or its checkpoints were removed). Nothing was "
            f"written. Start it over with restart=true (the old records are moved to {RESTARTED_DIR}/<time>/ "
            "inside the run dir), or launch into another run dir."
        )
    try:
        ckpt = find_checkpoint(run_dir)
        read_manifest(ckpt)  # a readable manifest of this checkpoint format
    except CheckpointError as err:
        hint = older_checkpoint_hint(run_dir, step_dirs[-1])
        raise RunDirError(
            f"{str(run_dir)!r} holds a run whose latest checkpoint cannot be read ({err}). Nothing was written. "
            f"Start it over with restart=true (the old records are moved to {RESTARTED_DIR}/<time>/),{hint} "
            "or launch into another run dir."
        ) from None
    return LaunchPlan("continue", checkpoint=ckpt)
