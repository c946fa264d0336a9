"""What one recipe run keeps between its steps and across a resume, for both recipe scripts.

* :func:`prepare_process`: device, CPU threads and the seeds of torch, NumPy and ``random``;
* :func:`resolve_run_dir`: where a run writes (a resumed run continues in its checkpoint's run dir);
* :class:`RunState`: the counters, the wall clock, the evaluation history; saved with every
  checkpoint and restored on resume (replaces the ``counters`` dict the loops used to mutate);
* :data:`EXIT_INTERRUPTED`: the exit status of a run stopped by SIGTERM / Ctrl-C with a checkpoint;
  :data:`EXIT_REFUSED`: a run refused before it starts.

The online recipe counts its progress in collected frames, the offline one in gradient updates:
:attr:`RunState.unit` says which, and :attr:`RunState.step` is that count (the logs' x axis, the
checkpoint's number, what the intervals ``eval.interval_*`` / ``checkpoint.interval_*`` measure).

Examples:
    >>> import tempfile, torch
    >>> from torchrl_atq.recipes.run.checkpoint import Checkpointer
    >>> state = RunState(unit="updates")
    >>> state.start_clock()
    >>> state.updates = 10
    >>> state.due(state.last_eval, 10), state.due(state.last_eval, 0)
    (True, False)
    >>> state.record_eval({"return": 5.0}, solved_return=4.0)
    >>> state.last_eval, state.best_eval, state.solved_at
    (10, 5.0, 10)
    >>> root = tempfile.mkdtemp()
    >>> net = torch.nn.Linear(1, 1)
    >>> path = state.save(Checkpointer(root), {"net": net})
    >>> resumed = RunState(unit="updates")
    >>> resumed.load(Checkpointer(root), path, {"net": net}, total=20, total_key="optim.num_updates")
    >>> resumed.updates, resumed.evaluations
    (10, [{'return': 5.0, 'updates': 10}])
"""

from __future__ import annotations

import json
import os
import random
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrl_atq.recipes.config import resolve_device
from torchrl_atq.recipes.run.checkpoint import Checkpointer, CheckpointError, find_checkpoint, read_manifest
from torchrl_atq.recipes.run.logging import truncate_csv_logs
from torchrl_atq.recipes.run.resources import append_line, write_file_atomic

__all__ = [
    "EXIT_INTERRUPTED",
    "EXIT_REFUSED",
    "SKIPPED_RUN_PARTS",
    "RunState",
    "checkpoint_is_final",
    "find_run_dirs",
    "prepare_process",
    "resolve_run_dir",
    "seed_everything",
]

#: exit status of a run stopped early with a checkpoint (EX_TEMPFAIL: resumable)
EXIT_INTERRUPTED = 75
#: exit status of a run refused before it starts: a wrong setting, dataset or checkpoint, a run dir that
#: cannot be continued, a replay buffer that cannot fit (2, as argparse's usage errors)
EXIT_REFUSED = 2
UNITS = ("frames", "updates")
#: folders inside a run dir that hold no run of their own: Hydra's copies, the earlier sessions' Hydra
#: files of resumed runs, and the records that ``restart=true`` moved aside
SKIPPED_RUN_PARTS = (".hydra", ".resume", ".restarted")
#: version of :meth:`RunState.state_dict`'s layout (bumped when a field changes meaning)
STATE_VERSION = 1
_OLDER_CODE = (
    "it was written by an older version of the recipes (before the shared RunState and SACUpdate "
    "step), which this code cannot continue: start a new run, or resume it with the version of "
    "the code that wrote it"
)


def seed_everything(seed: int) -> None:
    """Seed torch (CPU and CUDA), NumPy's global generator and Python's ``random``."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def prepare_process(device: Any, num_threads: int | None, seed: int) -> torch.device:
    """Resolve ``device`` (see :func:`~torchrl_atq.recipes.config.resolve_device`), set torch's CPU
    threads (``num_threads``; ``None`` keeps torch's default) and seed everything.

    Examples:
        >>> prepare_process("cpu", None, 0)
        device(type='cpu')
    """
    dev = resolve_device(device)
    if dev.type == "cpu" and num_threads is not None:
        torch.set_num_threads(int(num_threads))
    seed_everything(int(seed))
    return dev


def resolve_run_dir(resume: str | os.PathLike | None, run_dir: str | os.PathLike) -> tuple[Path, Path | None]:
    """``(run dir, checkpoint to resume or None)``.

    Without ``resume`` the run writes to ``run_dir``. With it (a run dir, its ``checkpoints/`` dir
    or one checkpoint, see :func:`~torchrl_atq.recipes.run.checkpoint.find_checkpoint`), the run
    continues in the directory that holds the checkpoint's ``checkpoints/``.
    """
    if not resume:
        return Path(run_dir), None
    ckpt = find_checkpoint(resume)
    return (ckpt.parent.parent if ckpt.parent.name == "checkpoints" else ckpt.parent), ckpt


def find_run_dirs(paths, is_run) -> list[Path]:
    """The run directories under ``paths``: each path itself if it holds a ``config.yaml``, else every
    folder below it that does, kept where ``is_run(folder)`` is true; Hydra's ``.hydra/`` copies and
    ``.resume`` and ``.restarted`` folders are skipped, duplicates dropped. Raises FileNotFoundError naming a path that
    does not exist; an empty list means no run was found (the caller says what a run holds).

    Examples:
        >>> import tempfile
        >>> root = Path(tempfile.mkdtemp())
        >>> for name in ("a", "b", "b/.hydra"):
        ...     (root / name).mkdir(parents=True); _ = (root / name / "config.yaml").write_text("seed: 0")
        >>> [p.name for p in find_run_dirs([root], lambda p: True)]
        ['a', 'b']
    """
    runs: list[Path] = []
    for p in map(Path, paths):
        if not p.exists():
            raise FileNotFoundError(f"{str(p)!r} does not exist (give run directories or a folder that holds them).")
        found = [p] if (p / "config.yaml").is_file() else [c.parent for c in sorted(p.rglob("config.yaml"))]
        for run in found:
            if any(part in run.parts for part in SKIPPED_RUN_PARTS) or run in runs:
                continue
            if is_run(run):
                runs.append(run)
    return runs


@dataclass
class RunState:
    """Counters, wall clock and evaluation history of one run; checkpointed, restored on resume.

    Args:
        unit: what the run's :attr:`step` counts: ``"frames"`` (online) or ``"updates"`` (offline).

    Attributes:
        frames, updates, episodes: collected frames, gradient updates, finished episodes.
        update_credit: fractional updates owed (online ``optim.utd_ratio``; also the updates a
            stop between two updates left undone).
        elapsed_s: wall time of the run over all its sessions (see :meth:`start_clock`).
        last_eval, last_ckpt, last_log: the :attr:`step` of the latest evaluation, checkpoint and
            log row (for :meth:`due`).
        best_eval, solved_at, solved_at_s: the best evaluation return; the step and wall time of the
            first evaluation at or above the env's solved return.
        evaluations: one dict per evaluation (also written to ``evaluations.jsonl``).

    A checkpoint stores :meth:`state_dict` as its counters (``state.pt`` and ``manifest.json``).
    Checkpoints of the recipes from before this class (and the shared update step) are refused
    with the reason: their optimizer states and counters are laid out differently.

    Examples:
        >>> s = RunState(unit="frames")
        >>> s.frames = 300
        >>> s.due(s.last_log, 100), s.step
        (True, 300)
        >>> RunState(unit="steps")
        Traceback (most recent call last):
        ...
        ValueError: RunState.unit must be one of 'frames', 'updates', got 'steps'.
    """

    unit: str = "frames"
    frames: int = 0
    updates: int = 0
    update_credit: float = 0.0
    episodes: int = 0
    elapsed_s: float = 0.0
    last_eval: int = 0
    last_ckpt: int = 0
    last_log: int = 0
    best_eval: float | None = None
    solved_at: int | None = None
    solved_at_s: float | None = None
    evaluations: list[dict] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.unit not in UNITS:
            raise ValueError(f"RunState.unit must be one of {', '.join(map(repr, UNITS))}, got {self.unit!r}.")
        self._t0: float | None = None
        self._session_t0 = 0.0
        self._session_step0 = 0

    # ------------------------------------------------------------------ progress and clock
    @property
    def step(self) -> int:
        """The run's progress in its unit: :attr:`frames` online, :attr:`updates` offline."""
        return self.frames if self.unit == "frames" else self.updates

    def due(self, last: int, interval: int) -> bool:
        """Whether ``interval`` (> 0; 0 means never) steps have passed since step ``last``."""
        return bool(interval) and self.step - last >= interval

    def start_clock(self) -> None:
        """Start this session's wall clock; :meth:`elapsed` continues from :attr:`elapsed_s`."""
        now = time.perf_counter()
        self._t0 = now - self.elapsed_s
        self._session_t0, self._session_step0 = now, self.step

    def elapsed(self) -> float:
        """Wall seconds of the whole run so far (all sessions); :attr:`elapsed_s` before :meth:`start_clock`."""
        return self.elapsed_s if self._t0 is None else time.perf_counter() - self._t0

    def session(self) -> dict:
        """``{"wall_s_this_session", "<unit>_this_session"}`` since :meth:`start_clock`."""
        return {
            "wall_s_this_session": round(time.perf_counter() - self._session_t0, 1),
            f"{self.unit}_this_session": self.step - self._session_step0,
        }

    # ------------------------------------------------------------------ evaluations
    def record_eval(
        self, row: Mapping[str, Any], *, solved_return: float | None = None, path: str | os.PathLike | None = None
    ) -> None:
        """Add an evaluation ``row`` (its ``"return"`` is required) at the current step: updates
        :attr:`last_eval`, :attr:`best_eval`, :attr:`solved_at`; appends a line to ``path``."""
        row = {**row, self.unit: self.step}
        ret = float(row["return"])
        self.last_eval = self.step
        self.best_eval = ret if self.best_eval is None else max(self.best_eval, ret)
        if solved_return is not None and self.solved_at is None and ret >= solved_return:
            self.solved_at, self.solved_at_s = self.step, self.elapsed()
        if path is not None:  # one write, cut back if it fails: a full disk leaves no torn line
            append_line(path, json.dumps(row))
        self.evaluations.append(row)

    def discard_after_checkpoint(self, run_dir: str | os.PathLike) -> None:
        """After a resume: drop what a killed run wrote after its checkpoint, the CSV log rows past
        :attr:`step` and the lines of ``evaluations.jsonl`` not in :attr:`evaluations`."""
        run_dir = Path(run_dir)
        truncate_csv_logs(run_dir / "logs", self.step)  # a no-op for the other logger backends
        path = run_dir / "evaluations.jsonl"
        lines = [json.dumps(row) + "\n" for row in self.evaluations]
        kept = "".join(lines).encode()
        try:
            with open(path, "rb") as f:
                prefix = f.read(len(kept))
        except FileNotFoundError:
            prefix = None
        if prefix == kept:  # the usual case: cut in place, which needs no free space on a full disk
            os.truncate(path, len(kept))
        else:
            write_file_atomic(path, kept.decode())

    def is_final(self, total: int) -> bool:
        """Whether this state is a finished run of ``total`` steps: :attr:`step` reached ``total``, the
        final evaluation was recorded there, and no update is owed (a stop during an online run's last
        batch, or before its final evaluation, leaves a state at ``total`` that is not final: a resume
        does the owed updates and the final evaluation).

        Examples:
            >>> s = RunState(unit="updates", updates=100, last_eval=90)
            >>> s.is_final(100)
            False
            >>> s.last_eval = 100
            >>> s.is_final(100), s.is_final(200)
            (True, False)
        """
        return self.step >= total and self.last_eval == self.step and self.update_credit < 1.0

    # ------------------------------------------------------------------ state and checkpoints
    def state_dict(self) -> dict:
        """Every field (with :attr:`elapsed_s` brought up to now) and the layout version."""
        self.elapsed_s = self.elapsed()
        return {"version": STATE_VERSION, **asdict(self)}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`state_dict`'s output. Raises ``ValueError`` saying why a state cannot be used."""
        state = dict(state)
        names = {f.name for f in fields(self)}
        if "version" not in state:
            raise ValueError(f"its counters {sorted(state)} have no run-state version: {_OLDER_CODE}.")
        if state["version"] != STATE_VERSION:
            raise ValueError(
                f"its run state has layout version {state['version']!r}; this code reads version {STATE_VERSION}."
            )
        if state.get("unit") != self.unit:
            raise ValueError(
                f"it counts {state.get('unit')!r}, this run counts {self.unit!r} "
                "(an online checkpoint for the offline recipe, or the reverse)."
            )
        missing = sorted(names - set(state))
        if missing:
            raise ValueError(f"its run state lacks {missing}.")
        for name in names:
            setattr(self, name, state[name])
        self.evaluations = [dict(row) for row in self.evaluations]

    def save(
        self, checkpointer: Checkpointer, objects: Mapping[str, Any], *, buffers: Mapping[str, Any] | None = None
    ) -> Path:
        """Checkpoint ``objects`` (and ``buffers``) with this state at :attr:`step`; returns its path."""
        self.last_ckpt = self.step
        return checkpointer.save(self.step, objects, buffers=buffers, counters=self.state_dict())

    def load(
        self,
        checkpointer: Checkpointer,
        path: str | os.PathLike,
        objects: Mapping[str, Any],
        *,
        buffers: Mapping[str, Any] | None = None,
        total: int,
        total_key: str,
    ) -> None:
        """Restore ``objects``, ``buffers`` and this state from the checkpoint at ``path``.

        Raises :class:`~torchrl_atq.recipes.run.checkpoint.CheckpointError` if the checkpoint does not
        fit (see :meth:`Checkpointer.load`), was written by an older version of the recipes, its
        run state cannot be read, or it is a finished run of ``total`` steps (the config value
        ``total_key``; :meth:`is_final`): nothing would be left to run.
        """
        manifest = read_manifest(path)
        missing = sorted(set(objects) - set(manifest.get("objects", [])))
        if missing or "version" not in manifest.get("counters", {}):
            raise CheckpointError(
                f"Checkpoint {manifest['path']!r} cannot be resumed: it holds the states {manifest.get('objects')} "
                f"and this run needs {sorted(objects)}; {_OLDER_CODE}."
            )
        counters = checkpointer.load(path, objects, buffers=buffers)
        try:
            self.load_state_dict(counters)
        except ValueError as err:
            raise CheckpointError(f"Checkpoint {str(path)!r} cannot be resumed: {err}") from None
        if self.is_final(total):
            raise CheckpointError(
                f"The checkpoint {str(path)!r} is at {self.step} {self.unit}, already >= {total_key}={total}: "
                f"the run is finished (raise {total_key} to train longer)."
            )


def checkpoint_is_final(manifest: Mapping[str, Any], total: int) -> bool:
    """Whether a checkpoint (its :func:`~torchrl_atq.recipes.run.checkpoint.read_manifest`) holds a finished
    run of ``total`` steps: :meth:`RunState.is_final` on its counters. A checkpoint at ``total`` whose
    run stopped before its final evaluation, or with updates owed, is not final: launched again, it
    continues. Without a readable run state (older code), reaching ``total`` counts as final.

    Examples:
        >>> counters = {**RunState(unit="updates", updates=100, last_eval=90).state_dict(), "elapsed_s": 0.0}
        >>> checkpoint_is_final({"step": 100, "counters": counters}, 100)
        False
        >>> checkpoint_is_final({"step": 100, "counters": {**counters, "last_eval": 100}}, 100)
        True
    """
    counters = manifest.get("counters") or {}
    try:
        state = RunState(unit=counters.get("unit", "frames"))
        state.load_state_dict(counters)
    except (ValueError, TypeError):
        return int(manifest["step"]) >= total
    return state.is_final(total)
