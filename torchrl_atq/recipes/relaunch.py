"""What launching a recipe again in a run directory that already holds a run does.

The same command run twice in the same run dir (an up-arrow in a shell, a sweep launched again with
``hydra.sweep.dir=<its dir>``, a SLURM requeue of a submitit job) must never lose or mix records.
:func:`plan_launch` reads the run dir and says what the launch does:

* an empty dir (or one with only Hydra's ``.hydra/`` and job log): a new run;
* a run whose latest checkpoint is unfinished: it continues from that checkpoint, as ``resume=`` does;
* a finished run: a ``summary.json`` that says finished where no checkpoint was kept is left as it is
  (:attr:`LaunchPlan.finished`); a latest checkpoint at the run's total is found finished by
  :meth:`~torchrl_atq.recipes.run_context.RunContext.restore`, after checking it is this run's;
* records without a usable checkpoint (killed before its first checkpoint, a corrupt latest
  checkpoint): refused with :class:`RunDirError`, whose message names ``restart=true`` (and
  ``resume=<older checkpoint>`` where one exists). Nothing is appended to such a dir.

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
    torchrl_atq.recipes.relaunch.RunDirError: ... restart=true ...
    >>> plan = plan_launch(root / "run", restart=True)
    >>> plan.kind, plan.moved_to.parent.name, sorted(p.name for p in plan.moved_to.iterdir())
    ('new', '.restarted', ['evaluations.jsonl'])
"""

from __future__ import annotations

import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from torchrl_atq.recipes.checkpoint import CheckpointError, find_checkpoint, read_manifest

__all__ = [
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
        older = [d for d in step_dirs if (d / "manifest.json").is_file()]
        hint = f" or continue from an older checkpoint with resume={older[-1]}," if older else ""
        raise RunDirError(
            f"{str(run_dir)!r} holds a run whose latest checkpoint cannot be read ({err}). Nothing was written. "
            f"Start it over with restart=true (the old records are moved to {RESTARTED_DIR}/<time>/),{hint} "
            "or launch into another run dir."
        ) from None
    return LaunchPlan("continue", checkpoint=ckpt)
