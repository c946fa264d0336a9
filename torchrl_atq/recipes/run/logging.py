"""TorchRL loggers (csv / tensorboard / wandb) and the training progress bar.

Examples:
    >>> import tempfile, pathlib
    >>> d = tempfile.mkdtemp()
    >>> logger = make_logger("csv", d, exp_name="logs")
    >>> log_metrics(logger, {"train/reward": 1.5, "eval/return": None}, step=100)
    >>> sorted(p.name for p in (pathlib.Path(d) / "logs" / "scalars").glob("*.csv"))
    ['train_reward.csv']
    >>> read_scalars(pathlib.Path(d) / "logs")["train_reward"]
    [(100, 1.5)]
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path

from torchrl.record.loggers import Logger, get_logger
from torchrl.record.loggers.csv import CSVLogger

from torchrl_atq.recipes.run.resources import append_line, write_file_atomic

__all__ = [
    "ESTIMATE_AFTER_UPDATES",
    "LOGGED_LOSS_KEYS",
    "RunEstimate",
    "evaluations_left",
    "format_duration",
    "format_estimate",
    "make_logger",
    "make_run_logger",
    "log_metrics",
    "close_logger",
    "truncate_csv_logs",
    "read_scalars",
    "ProgressBar",
    "MetricAverager",
    "scalar_file_name",
]


#: the loss outputs the recipes average into their training log (``train/<key>``); a key a loss does
#: not output is skipped. ``xi`` is the two-level estimators' stochastic level; the online recipe logs
#: the base level from the sampler itself (not for SAC), the offline one adds ``"base_level"`` here
LOGGED_LOSS_KEYS = ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy", "num_points", "xi")


def scalar_file_name(name: str) -> str:
    """The CSV file stem a metric name is written to (``/`` would make sub-directories)."""
    return name.replace("/", "_")


def make_logger(
    backend: str,
    run_dir: str | os.PathLike,
    *,
    exp_name: str = "logs",
    project: str = "torchrl-atq",
    wandb_mode: str = "online",
    config: Mapping | None = None,
    group: str | None = None,
) -> Logger | None:
    """A TorchRL logger writing under ``run_dir`` (``None`` for ``backend="none"``).

    ``"csv"`` writes ``run_dir/<exp_name>/scalars/<metric>.csv`` (appending, so a resumed run
    continues the same files); ``"tensorboard"`` event files under ``run_dir/<exp_name>``;
    ``"wandb"`` a run in ``project`` (``wandb_mode="offline"`` needs no network).
    """
    if backend in (None, "", "none"):
        return None
    if backend == "csv":
        return get_logger("csv", logger_name=str(run_dir), experiment_name=exp_name)
    if backend == "tensorboard":
        return get_logger("tensorboard", logger_name=str(run_dir), experiment_name=exp_name)
    if backend == "wandb":
        return get_logger(
            "wandb",
            logger_name=str(run_dir),
            experiment_name=exp_name,
            wandb_kwargs={"project": project, "mode": wandb_mode, "config": dict(config or {}), "group": group},
        )
    raise ValueError(f"Unknown logger backend {backend!r}; accepted: 'csv', 'tensorboard', 'wandb', 'none'.")


def make_run_logger(cfg, run_dir, group: str | None = None):
    """The TorchRL logger of a recipe config's ``logger`` node writing under ``run_dir/logs`` (``None``
    for backend none), with the resolved config attached (wandb)."""
    from omegaconf import OmegaConf

    return make_logger(
        cfg.logger.backend,
        run_dir,
        exp_name="logs",
        project=cfg.logger.project,
        wandb_mode=cfg.logger.wandb_mode,
        config=OmegaConf.to_container(cfg, resolve=True),
        group=group,
    )


def log_metrics(logger: Logger | None, metrics: Mapping[str, float | None], step: int) -> None:
    """Log every finite scalar of ``metrics`` at ``step`` (``None`` / NaN entries are skipped)."""
    if logger is None:
        return
    experiment = getattr(logger, "experiment", None)
    csv = isinstance(logger, CSVLogger) and isinstance(getattr(experiment, "log_dir", None), str)
    for name, value in metrics.items():
        if value is None:
            continue
        value = float(value)
        if not math.isfinite(value):
            continue
        if csv:  # TorchRL's CSV row, written in one write and cut back if it fails: no torn line on a full disk
            experiment.scalars[scalar_file_name(name)].append((step, value))
            path = os.path.join(experiment.log_dir, "scalars", scalar_file_name(name) + ".csv")
            append_line(path, ",".join([str(step), str(value)]))
        else:
            logger.log_scalar(scalar_file_name(name), value, step=step)


def close_logger(logger: Logger | None) -> None:
    """Close the logger's experiment if it has one to close (wandb runs, tensorboard writers)."""
    experiment = getattr(logger, "experiment", None)
    if experiment is not None and hasattr(experiment, "close"):
        experiment.close()


def truncate_csv_logs(log_dir: str | os.PathLike, max_step: int) -> int:
    """Drop the CSV rows logged after ``max_step`` (what a killed run wrote after its last
    checkpoint), so a resumed run does not log those steps twice. Returns the rows removed."""
    removed = 0
    scalars = Path(log_dir) / "scalars"
    if not scalars.is_dir():
        return 0
    for path in scalars.glob("*.csv"):
        lines = path.read_text().splitlines()
        keep = [ln for ln in lines if ln and int(float(ln.split(",")[0])) <= max_step]
        removed += len(lines) - len(keep)
        if len(keep) != len(lines):
            text = "".join(ln + "\n" for ln in keep)
            if lines[: len(keep)] == keep:  # rows are appended in step order: cut in place, no space needed
                os.truncate(path, len(text.encode()))
            else:
                write_file_atomic(path, text)
    return removed


def read_scalars(log_dir: str | os.PathLike) -> dict[str, list[tuple[int, float]]]:
    """``{metric: [(step, value), ...]}`` from a CSV log directory (last value wins per step)."""
    out = {}
    scalars = Path(log_dir) / "scalars"
    for path in sorted(scalars.glob("*.csv")):
        rows: dict[int, float] = {}
        for ln in path.read_text().splitlines():
            if not ln.strip():
                continue
            step, value = ln.split(",")[:2]
            rows[int(float(step))] = float(value)
        out[path.stem] = sorted(rows.items())
    return out


class ProgressBar:
    """A tqdm bar over the run's steps (``unit``: ``"frame"`` online, ``"update"`` offline) showing
    the latest return, base level and points per update.

    Examples:
        >>> bar = ProgressBar(total=1000, initial=0, disable=True, unit="update")
        >>> bar.update(100, {"return": 12.0, "b": 3, "points": 16.0})
        >>> bar.close()
    """

    def __init__(self, total: int, initial: int = 0, disable: bool = False, unit: str = "frame") -> None:
        import tqdm

        self._bar = tqdm.tqdm(total=total, initial=initial, unit=unit, disable=disable, dynamic_ncols=True)

    def update(self, steps: int, postfix: Mapping[str, float | None]) -> None:
        shown = {}
        for k, v in postfix.items():
            if v is None:
                continue
            shown[k] = f"{v:.4g}" if isinstance(v, float) else v
        self._bar.set_postfix(shown, refresh=False)
        self._bar.update(steps)

    def write(self, message: str) -> None:
        self._bar.write(message)

    def close(self) -> None:
        self._bar.close()


class MetricAverager:
    """Running sums of scalar metrics between two log calls.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> avg = MetricAverager()
        >>> avg.add("a", 1.0); avg.add_many("a", [2.0, 3.0])
        >>> avg.add_td(TensorDict({"loss": torch.tensor(4.0)}), ["loss", "missing"], prefix="train/")
        >>> avg.pop_means()
        {'a': 2.0, 'train/loss': 4.0}
        >>> avg.pop_means()
        {}
    """

    def __init__(self) -> None:
        self._sums: dict[str, float] = {}
        self._counts: dict[str, int] = {}

    def add(self, name: str, value: float) -> None:
        self._sums[name] = self._sums.get(name, 0.0) + float(value)
        self._counts[name] = self._counts.get(name, 0) + 1

    def add_many(self, name: str, values) -> None:
        for v in values:
            self.add(name, v)

    def add_td(self, td, keys, prefix: str = "") -> None:
        for key in keys:
            value = td.get(key, None)
            if value is not None:
                self.add(prefix + key, float(value))

    def pop_means(self) -> dict[str, float]:
        out = {k: self._sums[k] / self._counts[k] for k in self._sums}
        self._sums.clear()
        self._counts.clear()
        return out


#: gradient updates a run times before it prints the estimate of its time (:class:`RunEstimate`); the
#: first batch of updates of a session is not among them (it carries the first calls' one-time costs)
ESTIMATE_AFTER_UPDATES = 1000


def format_duration(seconds: float) -> str:
    """``seconds`` in the largest unit that keeps the number readable.

    Examples:
        >>> format_duration(42.4), format_duration(750), format_duration(3 * 3600), format_duration(4 * 86400)
        ('42 s', '12.5 min', '3.0 h', '4.0 days')
    """
    if seconds < 100:
        return f"{seconds:.0f} s"
    if seconds < 100 * 60:
        return f"{seconds / 60:.1f} min"
    if seconds < 48 * 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 86400:.1f} days"


def evaluations_left(total: int, last_eval: int, interval: int) -> int:
    """How many evaluations a run at ``last_eval`` (the step of its latest one) still does before its end
    at step ``total``: one every ``interval`` steps (0: none) before the end, and the final one.

    Examples:
        >>> evaluations_left(12_000, 1_000, 1_000), evaluations_left(3_000_000, 0, 10_000), evaluations_left(100, 0, 0)
        (11, 300, 1)
    """
    if total <= last_eval:
        return 0
    return -(-(total - last_eval) // interval) if interval > 0 else 1


def format_estimate(
    units_left: int,
    unit: str,
    seconds_per_unit: float,
    *,
    timed_updates: int,
    work: str,
    evals_left: int = 0,
    seconds_per_eval: float | None = None,
) -> str:
    """The line a run prints once it has timed its first updates (:class:`RunEstimate`): the time left,
    ``units_left`` (frames or updates) times ``seconds_per_unit`` (what ``work`` names, measured over
    ``timed_updates`` updates), plus ``evals_left`` evaluations at ``seconds_per_eval`` each where one was
    timed; what the estimate leaves out is said.

    Examples:
        >>> format_estimate(10_000, "frames", 0.02, timed_updates=1000, work="collection and updates",
        ...                 evals_left=11, seconds_per_eval=0.5)  # doctest: +NORMALIZE_WHITESPACE
        'Estimate: 3.4 min more. 10,000 frames left at 20.0 ms a frame (collection and updates, timed over
        1,000 updates), 11 evaluations at 0.50 s; checkpoints not counted.'
        >>> format_estimate(2_999_000, "updates", 0.05, timed_updates=1000, work="updates", evals_left=300)
        ... # doctest: +NORMALIZE_WHITESPACE
        'Estimate: 41.7 h more. 2,999,000 updates left at 50.0 ms an update (updates, timed over 1,000
        updates); the 300 evaluations and the checkpoints not counted.'
    """
    one = unit[:-1] if unit.endswith("s") else unit
    article = "an" if one[:1] in "aeiou" else "a"
    evals = f"{evals_left:,} evaluation{'' if evals_left == 1 else 's'}"
    seconds = units_left * seconds_per_unit
    line = (
        f"{units_left:,} {unit} left at {1000 * seconds_per_unit:.1f} ms {article} {one} "
        f"({work}, timed over {timed_updates:,} updates)"
    )
    if evals_left and seconds_per_eval is not None:
        seconds += evals_left * seconds_per_eval
        line += f", {evals} at {seconds_per_eval:.2f} s; checkpoints not counted."
    elif evals_left:
        line += f"; the {evals} and the checkpoints not counted."
    else:
        line += "; checkpoints not counted."
    return f"Estimate: {format_duration(seconds)} more. {line}"


class RunEstimate:
    """Times a run's first :data:`ESTIMATE_AFTER_UPDATES` gradient updates and says, once, how long the
    rest will take: the steps left times the measured cost of a step (collecting a frame and its updates
    online, one update offline), plus the evaluations left at their measured time.

    The clock starts at the first :meth:`mark` after this session's first updates (so a first batch's
    one-time costs are not counted) and stops at the mark where ``after`` more updates are done. Time
    spent inside :meth:`excluded` (evaluations, checkpoints) is not charged to the steps; evaluations are
    timed apart and counted with :func:`evaluations_left`.

    Args:
        total: the run's length in its unit (``collector.total_frames``, ``optim.num_updates``).
        unit: ``"frames"`` or ``"updates"``: what a step is.
        work: what a step's cost holds, for the line (``"collection and updates"``).
        eval_interval: steps between two evaluations (0: only the final one).
        updates: the updates done before this session (a resumed run's), which are not timed.
        after: the updates timed before the estimate (default :data:`ESTIMATE_AFTER_UPDATES`).
        clock: seconds (``time.perf_counter``; a test gives its own).

    Examples:
        >>> now = [0.0]
        >>> eta = RunEstimate(1000, "updates", work="updates", eval_interval=0, updates=0, after=10,
        ...                   clock=lambda: now[0])
        >>> eta.mark(1, 1, last_eval=0)   # the first update: the clock starts after it
        >>> now[0] = 2.0
        >>> with eta.excluded("evaluation"):
        ...     now[0] = 5.0                # 3 s of evaluation, not charged to the updates
        >>> now[0] = 5.5
        >>> eta.mark(11, 11, last_eval=0)  # doctest: +NORMALIZE_WHITESPACE
        'Estimate: 4.2 min more. 989 updates left at 250.0 ms an update (updates, timed over 10 updates),
        1 evaluation at 3.00 s; checkpoints not counted.'
        >>> eta.mark(12, 12, last_eval=0) is None  # said once
        True
    """

    def __init__(
        self,
        total: int,
        unit: str,
        *,
        work: str,
        eval_interval: int,
        updates: int,
        after: int = ESTIMATE_AFTER_UPDATES,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.total, self.unit, self.work = int(total), unit, work
        self.eval_interval, self.after, self._clock = int(eval_interval), int(after), clock
        self._updates_before = int(updates)
        self._start: tuple[float, int, int, float] | None = None  # time, step, updates, excluded time then
        self._excluded = 0.0
        self._eval_times: list[float] = []
        self.done = False

    @contextlib.contextmanager
    def excluded(self, what: str = "checkpoint") -> Iterator[None]:
        """Time spent inside is not charged to the steps; ``what="evaluation"`` also times an evaluation."""
        t0 = self._clock()
        try:
            yield
        finally:
            dt = self._clock() - t0
            self._excluded += dt
            if what == "evaluation":
                self._eval_times.append(dt)

    def mark(self, step: int, updates: int, *, last_eval: int) -> str | None:
        """Call where a step's work is done (online: after each batch's updates; offline: after each
        update), with the run's step, its update count and the step of its latest evaluation. Returns the
        estimate's line once, when ``after`` updates have been timed and steps are left; else ``None``."""
        if self.done:
            return None
        if self._start is None:
            if updates > self._updates_before:
                self._start = (self._clock(), step, updates, self._excluded)
            return None
        t0, step0, updates0, excluded0 = self._start
        if updates - updates0 < self.after or step <= step0:
            return None
        self.done = True
        left = self.total - step
        if left <= 0:
            return None
        per_step = max(self._clock() - t0 - (self._excluded - excluded0), 0.0) / (step - step0)
        per_eval = sum(self._eval_times) / len(self._eval_times) if self._eval_times else None
        return format_estimate(
            left,
            self.unit,
            per_step,
            timed_updates=updates - updates0,
            work=self.work,
            evals_left=evaluations_left(self.total, last_eval, self.eval_interval),
            seconds_per_eval=per_eval,
        )
