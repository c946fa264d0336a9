"""One recipe run's directory and everything written there, for both recipe scripts.

:class:`RunContext` owns the run directory (a resumed run continues in its checkpoint's), the
:class:`~torchrl_atq.recipes.run.run_state.RunState` (counters, clock, evaluations), the checkpoints
(what they hold and the resume from one), ``config.yaml``, the logger, ``evaluations.jsonl``,
``summary.json`` and the closing message (how to continue a stopped run). A recipe script builds
its pieces, hands the ones with a state to :meth:`RunContext.restore`, and keeps only its loop.

Examples:
    >>> import tempfile, torch
    >>> from omegaconf import OmegaConf
    >>> cfg = OmegaConf.create({"device": "cpu", "num_threads": None, "seed": 0, "resume": None,
    ...                         "checkpoint": {"keep": 2},
    ...                         "logger": {"backend": "none", "project": "p", "wandb_mode": "offline"}})
    >>> root = tempfile.mkdtemp()
    >>> net = torch.nn.Linear(1, 1)
    >>> run = RunContext(cfg, root, unit="updates")
    >>> run.restore({"net": net}, metadata={}, total=10, total_key="optim.num_updates")
    >>> run.open_logger()
    >>> run.state.updates = 4
    >>> run.record_eval({"return": 1.5})
    >>> path = run.save_checkpoint()
    >>> summary = run.finish({"seed": 0}, interrupted=None, checkpoint=path, done="done")
    done
    >>> summary["finished"], summary["updates"], path.name
    (True, 4, 'step_000000000004')
    >>> resumed = RunContext(OmegaConf.merge(cfg, {"resume": root}), "elsewhere", unit="updates", announce=True)
    ... # doctest: +ELLIPSIS
    Run dir: ...
    >>> resumed.restore({"net": net}, metadata={}, total=10, total_key="optim.num_updates")  # doctest: +ELLIPSIS
    Resumed ... at 4 updates
    >>> str(resumed.run_dir) == root, resumed.state.evaluations
    (True, [{'return': 1.5, 'updates': 4}])
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from ..config import ConfigError
from ..data.transitions import DatasetError
from ..training.evaluation import VideoError
from .checkpoint import Checkpointer, CheckpointError, find_checkpoint, read_manifest
from .finite import FiniteCheck, check_batch
from .logging import close_logger, log_metrics, make_run_logger, truncate_csv_logs
from .provenance import code_commit
from .relaunch import (
    RESTARTED_DIR,
    RunDirError,
    current_job_id,
    lock_run_dir,
    older_checkpoint_hint,
    plan_launch,
    read_summary,
)
from .resources import NoSpaceError, ResourceError, RunFault, format_bytes, write_file_atomic
from .run_state import (
    EXIT_INTERRUPTED,
    EXIT_REFUSED,
    RunState,
    checkpoint_is_final,
    prepare_process,
    resolve_run_dir,
)
from .signals import hand_over_to_requeue
from .sweep_signals import joblib_sweep_dir, sweep_stop_requested

__all__ = [
    "GPU_SIZED",
    "REFUSALS",
    "TRACEBACK_ENV",
    "RunContext",
    "exit_if_interrupted",
    "exit_on_fault",
    "gpu_sized_line",
    "gpu_sized_settings",
    "shown_path",
    "skip_if_sweep_stopped",
]

#: what refuses a run before it trains (a :class:`~torchrl_atq.recipes.run.relaunch.RunDirError` is a
#: :class:`~torchrl_atq.recipes.run.checkpoint.CheckpointError`): :class:`exit_on_fault` prints the message
#: without a traceback and exits with :data:`~torchrl_atq.recipes.run.run_state.EXIT_REFUSED`; a
#: :class:`~torchrl_atq.recipes.training.evaluation.VideoError`: ``eval.video`` on a machine that cannot render
REFUSALS = (ConfigError, DatasetError, CheckpointError, ResourceError, VideoError)
#: set to ``1``, a refusal prints its Python traceback too (the variable Hydra reads for its own errors)
TRACEBACK_ENV = "HYDRA_FULL_ERROR"
#: the settings at or above which a preset is a GPU run (the paper's 1M frames and 3M updates, M = 10
#: levels: up to 2^10 points an actor update); on a CPU the run says so in one line before it trains.
#: Each maps to the threshold and the value suggested for a CPU (the CPU studies' sizes)
GPU_SIZED = {
    "collector.total_frames": (1_000_000, 50_000),
    "optim.num_updates": (1_000_000, 20_000),
    "estimator.max_level": (9, 5),
}


def exit_if_interrupted(summary: Mapping[str, Any]) -> None:
    """End the process when the run of ``summary`` stopped before its end; a recipe's Hydra ``main``
    calls it last. Inside a submitit job stopped by its preemption / time-limit signal or SIGTERM, the
    job is handed to submitit's own checkpoint-and-requeue handler (the requeued job continues from
    the checkpoint just written, see :mod:`~torchrl_atq.recipes.run.relaunch`). In a job of a joblib sweep
    it returns: an exit there would make joblib end the other jobs before their checkpoints are written,
    and the launcher exits with status 75 itself (:mod:`~torchrl_atq.recipes.run.sweep_signals`). Otherwise
    the exit status is :data:`~torchrl_atq.recipes.run.run_state.EXIT_INTERRUPTED` (75, resumable)."""
    if not summary["finished"]:
        hand_over_to_requeue(summary.get("interrupted"))  # returns only where no submitit handler is installed
        if joblib_sweep_dir() is not None:
            return
        raise SystemExit(EXIT_INTERRUPTED)


class exit_on_fault:
    """Around a recipe's ``train`` in its Hydra ``main``: a :class:`~torchrl_atq.recipes.run.resources.RunFault`
    (a full disk, a diverged update) ends the process with its message on stderr and its own exit status
    (74, 65; :data:`~torchrl_atq.recipes.run.resources.EXIT_STATUSES`), without a traceback and without the
    requeue hand-over of a requested stop: a SLURM or submitit requeue would meet the same fault again.
    In a job of a joblib sweep it prints the message and returns (an exit there would end the other jobs
    before their checkpoints; the run's ``summary.json`` records the fault).

    A refusal (:data:`REFUSALS`: a wrong setting, dataset or checkpoint, a run dir that cannot be
    continued, a replay buffer that cannot fit) ends the process the same way, with ``Refused:`` and the
    message on stderr and :data:`~torchrl_atq.recipes.run.run_state.EXIT_REFUSED` (2). In a job of a Hydra
    multirun (any launcher) a refusal is raised on as before, to Hydra's ``run_job``, which records that
    job as failed while the sweep's other jobs run. With ``HYDRA_FULL_ERROR=1`` (:data:`TRACEBACK_ENV`)
    a refusal's traceback is printed above its message, with the same exit status (a fault never prints one).

    Examples:
        >>> from torchrl_atq.recipes.config import ConfigError
        >>> from torchrl_atq.recipes.run.resources import NoSpaceError
        >>> with exit_on_fault():
        ...     raise NoSpaceError("No space left in 'runs': ...")
        Traceback (most recent call last):
        ...
        SystemExit: 74
        >>> with exit_on_fault():
        ...     raise ConfigError("Invalid configuration: ...")
        Traceback (most recent call last):
        ...
        SystemExit: 2
    """

    def __enter__(self) -> exit_on_fault:
        return self

    def __exit__(self, kind, err, tb) -> bool:
        if isinstance(err, RunFault):  # never with a traceback: the message says where the run is and what to do
            print(f"Stopped: {err}", file=sys.stderr, flush=True)
            if joblib_sweep_dir() is not None:
                return True
            raise SystemExit(err.exit_status) from None
        if isinstance(err, REFUSALS) and not _in_multirun():
            _print_error("Refused", err)
            if os.environ.get(TRACEBACK_ENV) != "1":
                hint = f"(exit status {EXIT_REFUSED}; {TRACEBACK_ENV}=1 shows the traceback)"
                print(hint, file=sys.stderr, flush=True)
            raise SystemExit(EXIT_REFUSED) from None
        return False


def _print_error(what: str, err: BaseException) -> None:
    """``<what>: <message>`` on stderr, below the traceback where :data:`TRACEBACK_ENV` asks for it."""
    if os.environ.get(TRACEBACK_ENV) == "1":
        traceback.print_exception(type(err), err, err.__traceback__, file=sys.stderr)
    print(f"{what}: {err}", file=sys.stderr, flush=True)


def _in_multirun() -> bool:
    """Whether this process runs a job of a Hydra multirun (basic, joblib or submitit launcher)."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def shown_path(path: str | os.PathLike) -> str:
    """``path`` relative to the working directory where it lies below it (as a user typed it), else absolute.

    Examples:
        >>> shown_path(Path.cwd() / "runs" / "a"), shown_path("/elsewhere/b")
        ('runs/a', '/elsewhere/b')
    """
    path = Path(path).absolute()
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def gpu_sized_settings(cfg: DictConfig) -> dict[str, int]:
    """The settings of ``cfg`` at or above a GPU run's size (:data:`GPU_SIZED`), by key. The estimator's
    ``max_level`` counts only for an estimator that draws points (not ``estimator.kind=sac``, which the
    offline baselines CQL, IQL and BC set too).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.create({"collector": {"total_frames": 1_000_000},
        ...                         "estimator": {"kind": "atq", "max_level": 10}})
        >>> gpu_sized_settings(cfg)
        {'collector.total_frames': 1000000, 'estimator.max_level': 10}
        >>> gpu_sized_settings(OmegaConf.merge(cfg, {"estimator": {"kind": "sac"}, "collector": {"total_frames": 12}}))
        {}
    """
    found = {}
    for key, (threshold, _) in GPU_SIZED.items():
        value = OmegaConf.select(cfg, key, default=None)
        if key == "estimator.max_level" and OmegaConf.select(cfg, "estimator.kind", default=None) == "sac":
            continue
        if isinstance(value, int) and value >= threshold:
            found[key] = value
    return found


def gpu_sized_line(cfg: DictConfig) -> str | None:
    """One line saying that ``cfg`` is sized for a GPU and which settings to lower (a CPU run prints it
    before it trains), or ``None`` (:func:`gpu_sized_settings`).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> print(gpu_sized_line(OmegaConf.create({"optim": {"num_updates": 3_000_000}})))
        ... # doctest: +NORMALIZE_WHITESPACE
        On a CPU: optim.num_updates=3000000 is sized for a GPU (a paper run: days on a CPU); lower it,
        e.g. optim.num_updates=20000, as the CPU study presets do.
    """
    found = gpu_sized_settings(cfg)
    if not found:
        return None
    given = " and ".join(f"{k}={v}" for k, v in found.items())
    lower = " ".join(f"{k}={GPU_SIZED[k][1]}" for k in found)
    verb, them = ("is", "it") if len(found) == 1 else ("are", "them")
    return (
        f"On a CPU: {given} {verb} sized for a GPU (a paper run: days on a CPU); lower {them}, e.g. "
        f"{lower}, as the CPU study presets do."
    )


def skip_if_sweep_stopped() -> bool:
    """``True`` (and one line saying so) when this is a job of a joblib sweep whose launcher was told to
    stop before the job began: the recipe's ``main`` returns without starting the run, which the same
    command launched again starts (:mod:`~torchrl_atq.recipes.run.sweep_signals`)."""
    name = sweep_stop_requested()
    if name is not None:
        print(f"Not started: the sweep was stopped by {name}; launch it again to run this job.", flush=True)
    return name is not None


def _truncate_lines(path: Path, keep: int) -> None:
    """Cut ``path`` back to its first ``keep`` lines in place (``truncate``: needs no free space)."""
    if not path.is_file():
        return
    with open(path, "rb+") as f:
        end = 0
        for _ in range(keep):
            line = f.readline()
            if not line:
                return
            end += len(line)
        f.truncate(end)


def _remove_dead_writers_leftovers(root: Path) -> None:
    """Remove the temporary checkpoints that writers which died while saving left under ``root``, and
    say so in one line (the caller holds the run dir's lock, so no writer of it is alive)."""
    removed = Checkpointer(root).remove_leftovers()
    if removed:
        names = ", ".join(path.name for path, _ in removed)
        size = format_bytes(sum(n for _, n in removed))
        print(f"Removed what a run that ended while checkpointing left in {root} ({size}): {names}", flush=True)


class RunContext:
    """The run directory, run state, checkpoints, logger and summary of one recipe run.

    Creating it prepares the process (:func:`~torchrl_atq.recipes.run.run_state.prepare_process`: the
    device, torch's CPU threads, the seeds of torch, NumPy and ``random``) and the run directory.

    Args:
        cfg: the run's Hydra config (``device``, ``num_threads``, ``seed``, ``resume``,
            ``checkpoint.keep`` and ``logger.*`` are read here).
        run_dir: where the run writes; with ``cfg.resume`` the run continues in the directory
            of the checkpoint it names instead (:func:`~torchrl_atq.recipes.run.run_state.resolve_run_dir`).
            Without it, a ``run_dir`` that already holds a run is continued from its latest checkpoint,
            left as it is if finished, or refused if it has records but no usable checkpoint;
            ``cfg.restart`` (default false) moves its records aside and starts over
            (:func:`~torchrl_atq.recipes.run.relaunch.plan_launch`).
        unit: what the run's step counts, ``"frames"`` (online) or ``"updates"`` (offline).
        announce: print the run dir, as the run's first line, and on a CPU the line that says a preset is
            sized for a GPU (:func:`gpu_sized_line`); the recipe scripts ask for them.

    Attributes:
        device (torch.device): where the run trains.
        run_dir (Path), resume_from (Path or None): the directory and the checkpoint resumed from.
        already_finished (bool): the run dir holds this run, finished: after :meth:`restore` the script
            returns :meth:`finished_summary` and trains nothing.
        state (RunState): counters, clock and evaluations (checkpointed).
        logger: the TorchRL logger once :meth:`open_logger` ran (``None`` for backend none).
    """

    def __init__(self, cfg: DictConfig, run_dir: str | os.PathLike, *, unit: str, announce: bool = False) -> None:
        self.cfg = cfg
        self.device = prepare_process(cfg.device, cfg.num_threads, cfg.seed)
        self.run_dir, self.resume_from = resolve_run_dir(cfg.resume, run_dir)
        if announce:
            print(f"Run dir: {shown_path(self.run_dir)}", flush=True)  # the run's first line
        self._lock = lock_run_dir(self.run_dir)  # one process per run dir; released when this one ends
        if self._lock is not None:  # no other writer is alive: a temporary checkpoint is a dead one's
            _remove_dead_writers_leftovers(self.run_dir / "checkpoints")
        self.relaunched = False  # continuing the run found in run_dir, without resume=
        self.already_finished = False
        self._finished_ckpt: Path | None = None
        if self.resume_from is None:
            plan = plan_launch(self.run_dir, restart=bool(cfg.get("restart", False)), job_id=current_job_id())
            if plan.moved_to is not None:
                print(f"restart=true: the earlier run's records were moved to {plan.moved_to}", flush=True)
            if plan.finished:
                self.already_finished = True  # committed records, no checkpoints: nothing to compare
            elif plan.checkpoint is not None:
                self.resume_from, self.relaunched = plan.checkpoint, True
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if announce and self.device.type == "cpu" and not self.already_finished:
            line = gpu_sized_line(cfg)
            if line is not None:
                print(line, flush=True)
        self.state = RunState(unit=unit)
        self.logger = None
        self.checkpointer: Checkpointer | None = None
        self._objects: dict[str, Any] = {}
        self._buffers: Mapping[str, Any] | None = None
        self.finite = FiniteCheck(self.device, last_checkpoint=self.last_checkpoint)  # restore() sets its start

    @property
    def resuming(self) -> bool:
        return self.resume_from is not None

    def restore(
        self,
        objects: Mapping[str, Any],
        *,
        metadata: Mapping[str, Any],
        buffers: Mapping[str, Any] | None = None,
        total: int,
        total_key: str,
        metadata_defaults: Mapping[str, Any] | None = None,
    ) -> None:
        """Name what every checkpoint holds (``objects`` with a ``state_dict``; ``None`` values are
        skipped, ``buffers``: replay buffers) and the settings a resume must share (``metadata``);
        on a resume, load them and the run state from ``resume_from`` (refused with the reason if the
        checkpoint does not fit or is already at ``total``, the config value ``total_key``). Then
        write ``config.yaml``: only once a checkpoint is known to fit, so a refused resume leaves the
        run's record intact. ``metadata_defaults``: the values of settings that older checkpoints do not
        record (:class:`~torchrl_atq.recipes.run.checkpoint.Checkpointer`)."""
        self._objects = {name: obj for name, obj in objects.items() if obj is not None}
        self._buffers = buffers
        self.checkpointer = Checkpointer(
            self.run_dir / "checkpoints",
            metadata=dict(metadata),
            keep=self.cfg.checkpoint.keep,
            metadata_defaults=metadata_defaults,
        )
        if self.already_finished:
            return
        if self.relaunched:
            manifest = read_manifest(self.resume_from)
            try:
                self.checkpointer.check_metadata(manifest)
            except CheckpointError as err:
                raise RunDirError(
                    f"{str(self.run_dir)!r} already holds another run: {err} Launch into another run dir, or "
                    f"start over there with restart=true (its records are moved to {RESTARTED_DIR}/<time>/)."
                ) from None
            if checkpoint_is_final(manifest, total):
                self.already_finished, self._finished_ckpt = True, self.resume_from
                self.resume_from = None
                return
        if self.resuming:
            try:
                self.state.load(
                    self.checkpointer,
                    self.resume_from,
                    self._objects,
                    buffers=buffers,
                    total=total,
                    total_key=total_key,
                )
            except CheckpointError as err:
                if not self.relaunched:
                    raise
                hint = older_checkpoint_hint(self.run_dir, self.resume_from)
                raise RunDirError(
                    f"Launched again in {str(self.run_dir)!r}, whose latest checkpoint cannot be continued: {err} "
                    f"Nothing was written. Start it over with restart=true (its records are moved to "
                    f"{RESTARTED_DIR}/<time>/),{hint} or launch into another run dir."
                ) from None
            detail = "".join(f", {name} {len(buf)}" for name, buf in (buffers or {}).items())
            again = " (launched again in its run dir: it continues)" if self.relaunched else ""
            print(f"Resumed {self.resume_from} at {self.state.step} {self.state.unit}{detail}{again}", flush=True)
        write_file_atomic(self.run_dir / "config.yaml", OmegaConf.to_yaml(self.cfg, resolve=True))
        self.finite = FiniteCheck(self.device, start=self.state.updates, last_checkpoint=self.last_checkpoint)

    def finished_summary(self) -> dict:
        """For an :attr:`already_finished` run: say so (one line) and return its ``summary.json``,
        untouched (a minimal one if it has none)."""
        summary = read_summary(self.run_dir)
        if summary is None:
            step = read_manifest(self._finished_ckpt)["step"] if self._finished_ckpt is not None else None
            summary = {"finished": True, "run_dir": str(self.run_dir), self.state.unit: step}
        print(
            f"Already finished: {self.run_dir} ({summary.get(self.state.unit)} {self.state.unit}); left as it is "
            "(restart=true starts it over).",
            flush=True,
        )
        self.release()
        return summary

    def release(self) -> None:
        """Let other processes launch into the run dir (:func:`~torchrl_atq.recipes.run.relaunch.lock_run_dir`);
        :meth:`finish` and :meth:`finished_summary` call it, and the system does when the process ends."""
        if self._lock is not None:
            self._lock.close()
            self._lock = None

    def open_logger(self, group: str | None = None):
        """Open the run's logger (:func:`~torchrl_atq.recipes.run.logging.make_run_logger`); on a resume,
        first drop the log rows and evaluations a killed run wrote after its checkpoint."""
        self.logger = make_run_logger(self.cfg, self.run_dir, group=group)
        if self.resuming:
            self.state.discard_after_checkpoint(self.run_dir)
        return self.logger

    def log(self, metrics: Mapping[str, float | None]) -> None:
        """Log ``metrics`` at the run's current step (``None`` values are skipped)."""
        log_metrics(self.logger, metrics, self.state.step)

    def record_eval(self, row: Mapping[str, Any], solved_return: float | None = None) -> None:
        """Add an evaluation row to the run state and to ``evaluations.jsonl`` (after the updates'
        finite check: an evaluation of diverged weights is not recorded)."""
        self.finite.flush()
        self.state.record_eval(row, solved_return=solved_return, path=self.run_dir / "evaluations.jsonl")

    def save_checkpoint(self) -> Path:
        """Checkpoint the objects, buffers and run state at the current step; returns its path. The
        updates' finite check is read first, so a checkpoint never holds diverged weights."""
        self.finite.flush()
        return self.state.save(self.checkpointer, self._objects, buffers=self._buffers)

    def last_checkpoint(self) -> str | None:
        """The path of the run's latest complete checkpoint, or ``None``."""
        try:
            return str(find_checkpoint(self.run_dir / "checkpoints"))
        except CheckpointError:
            return None

    def check_batch(self, batch) -> None:
        """Stop (:class:`~torchrl_atq.recipes.run.finite.NonFiniteError`) at a collected batch with non-finite
        rewards or actions (:func:`~torchrl_atq.recipes.run.finite.check_batch`); the run's frames include it."""
        check_batch(batch, frames=self.state.frames, last_checkpoint=self.last_checkpoint)

    @contextlib.contextmanager
    def stop_on_faults(self, *close):
        """Around a recipe's loop: on a :class:`~torchrl_atq.recipes.run.resources.RunFault`, call each of
        ``close`` (``None`` entries skipped: the progress bar's, the envs' and the collector's close), then
        :meth:`stop_on_fault`, and let the fault go on to :class:`exit_on_fault`."""
        try:
            yield self
        except RunFault as fault:
            for fn in close:
                if fn is not None:
                    fn()
            raise self.stop_on_fault(fault) from None

    def stop_on_fault(self, fault: RunFault) -> RunFault:
        """After ``fault`` stopped the loop: cut the records back to the last checkpoint (the
        evaluations and CSV log rows past it, by truncating in place: no space needed), record the fault
        in ``summary.json`` (where it fits), close the logger and release the run dir. Returns ``fault``
        for the caller to raise; :class:`exit_on_fault` turns it into the message and the exit status."""
        summary = {"finished": False, "interrupted": None, "fault": fault.kind, "exit_status": fault.exit_status}
        summary.update(message=str(fault), checkpoint=self.last_checkpoint(), run_dir=str(self.run_dir))
        if summary["checkpoint"] is not None:
            manifest = read_manifest(summary["checkpoint"])
            counters = manifest.get("counters") or {}
            keep = len(counters.get("evaluations") or [])
            _truncate_lines(self.run_dir / "evaluations.jsonl", keep)
            truncate_csv_logs(self.run_dir / "logs", int(manifest["step"]))
            summary.update({k: counters[k] for k in ("frames", "updates", "episodes") if k in counters})
        summary["code_commit"] = code_commit()
        try:
            close_logger(self.logger)
            write_file_atomic(self.run_dir / "summary.json", json.dumps(summary, indent=1))
        except NoSpaceError:
            pass  # the disk is full: the records and the checkpoint say where the run is
        self.release()
        return fault

    def finish(
        self, summary: Mapping[str, Any], *, interrupted: str | None, checkpoint: Path, done: str | None = None
    ) -> dict:
        """Complete ``summary`` with the run's status, counters and clock, write ``summary.json``,
        close the logger and print ``done`` (if given, for a finished run) or how to continue (a run stopped
        by the signal named ``interrupted``).
        Returns the summary."""
        state = self.state
        counters = {"updates": state.updates}
        if state.unit == "frames":  # an offline run has no frames, episodes or fractional update credit
            counters = {"frames": state.frames, **counters, "episodes": state.episodes}
            counters["update_credit"] = state.update_credit
        summary = {
            **summary,
            "finished": interrupted is None,
            "interrupted": interrupted,
            "checkpoint": str(checkpoint),
            "run_dir": str(self.run_dir),
            **counters,
            "best_eval": state.best_eval,
            "elapsed_s": state.elapsed(),
            **state.session(),
            "code_commit": code_commit(),  # the code of this session (the study tools' provenance)
        }
        write_file_atomic(self.run_dir / "summary.json", json.dumps(summary, indent=1))
        close_logger(self.logger)
        self.release()
        if interrupted is not None:
            print(
                f"Stopped by {interrupted} at {state.step} {state.unit}; checkpoint {checkpoint}. "
                f"Continue with the same command in the same run dir, or with: resume={self.run_dir}",
                flush=True,
            )
        elif done is not None:
            print(done, flush=True)
        return summary
