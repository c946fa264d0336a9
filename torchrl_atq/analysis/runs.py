"""Reading recipe run directories: one run finder, one run reader, one settings filter.

A run directory is what ``atq_sac_online.py`` / ``atq_sac_offline.py`` write (or the copy of its
small files that ``study.py records`` makes): ``config.yaml``, and some of ``summary.json``,
``evaluations.jsonl``, ``logs/scalars/*.csv``, ``checkpoints/``. The plots
(:mod:`~torchrl_atq.analysis.curves`) and the study statistics (:mod:`~torchrl_atq.analysis.study`)
both read runs through :func:`find_runs` and :func:`read_run`, and tell settings from bookkeeping
with :func:`settings_of`.

Examples:
    >>> import json, tempfile
    >>> from pathlib import Path
    >>> run = Path(tempfile.mkdtemp()) / "atq_seed0"
    >>> (run / "logs" / "scalars").mkdir(parents=True)
    >>> _ = (run / "config.yaml").write_text(
    ...     "seed: 0\\nenv: {name: Hopper-v5}\\nestimator: {kind: atq}\\ncollector: {total_frames: 100}\\n"
    ...     "logger: {backend: csv}\\n")
    >>> _ = (run / "logs" / "scalars" / "eval_return.csv").write_text("100,5.0\\n")
    >>> [p.name for p in find_runs([run.parent], require=("logs/scalars",), prog="plot.py")]
    ['atq_seed0']
    >>> r = read_run(run)
    >>> r["env"], r["unit"], r["method"], r["seed"], r["scalars"]["eval_return"]
    ('Hopper-v5', 'frames', 'atq', 0, [(100, 5.0)])
    >>> settings_of(r["config"], PLOT_FREE_KEYS)  # a run length is not a setting of a plot group
    {'env.name': 'Hopper-v5', 'estimator.kind': 'atq'}
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from pathlib import Path

from torchrl_atq.recipes.algorithms import BASELINE_ALGOS, get_algorithm
from torchrl_atq.recipes.config import RESUMABLE_CHANGES, flatten_config, key_in
from torchrl_atq.recipes.run.logging import read_scalars
from torchrl_atq.recipes.run.run_state import find_run_dirs

__all__ = [
    "BOOKKEEPING_KEYS",
    "PLOT_FREE_KEYS",
    "AnalysisError",
    "find_runs",
    "read_run",
    "record_path",
    "settings_of",
]

#: config keys that never change what a run trains or measures: the seed (what is aggregated over),
#: where and how it runs, what it writes and shows, and a study preset's own bookkeeping (``study.*``;
#: the arm's real setting is ``estimator.base_level``)
BOOKKEEPING_KEYS = (
    "seed",
    "resume",
    "device",
    "num_threads",
    "progress_bar",
    "logger",
    "checkpoint",
    "hydra",
    "replay_buffer.scratch_dir",
    "study",
    "run_label",  # the online run's name in its run dir
)
#: what a resumed run may change that still makes another run: how many envs collect side by side
RUN_CHANGING_RESUMABLE = ("collector.num_workers", "collector.num_envs")
#: keys that do not separate the groups of a plot: the bookkeeping, what a resumed run may change
#: (run lengths, the evaluation schedule, how the critics are called; not the collector's envs) and the
#: offline run length
PLOT_FREE_KEYS = (
    *BOOKKEEPING_KEYS,
    *(k for k in RESUMABLE_CHANGES if k not in RUN_CHANGING_RESUMABLE),
    "optim.num_updates",
)


#: the repository's root: a study CSV names the runs that lie under it relative to it
REPO_ROOT = Path(__file__).resolve().parents[2]


def record_path(path) -> str:
    """How a study CSV names a run dir: relative to the repository root when the run lies under it
    (the committed records, a ``runs/`` folder of the checkout), else the path as given.

    Examples:
        >>> record_path(REPO_ROOT / "docs" / "results" / "runs" / "Hopper-v5" / "sweep" / "sac_seed0")
        'docs/results/runs/Hopper-v5/sweep/sac_seed0'
    """
    try:
        return Path(path).resolve().relative_to(REPO_ROOT).as_posix()
    except ValueError:
        return str(path)


class AnalysisError(SystemExit):
    """A refusal of an analysis command: the message says what is wrong and what is accepted; the
    command exits with status 2 and the message prefixed by the program's name.

    Examples:
        >>> err = AnalysisError("no run directories under ['x']", prog="plot.py")
        >>> str(err), err.code, err.prog
        ("no run directories under ['x']", 2, 'plot.py')
    """

    def __init__(self, message: str, prog: str = "torchrl_atq.analysis") -> None:
        super().__init__(f"{prog}: {message}")
        self.message = message
        self.prog = prog
        self.code = 2

    def __str__(self) -> str:
        return self.message


def find_runs(paths: Iterable, *, require: Iterable[str], prog: str, error=AnalysisError) -> list[Path]:
    """The run directories under ``paths`` (a folder with ``config.yaml``; Hydra's ``.hydra/`` copies
    skipped) that hold at least one of the relative paths ``require``. Raises ``error`` (an
    :class:`AnalysisError` subclass) for a path that does not exist or when no run is found."""
    require = tuple(require)
    paths = [str(p) for p in paths]
    try:
        runs = find_run_dirs(paths, lambda run: any((run / f).exists() for f in require))
    except FileNotFoundError as err:
        raise error(str(err), prog=prog) from None
    if not runs:
        raise error(
            f"no run directories under {paths}: a run holds config.yaml and {' or '.join(require)} "
            "(as atq_sac_online.py / atq_sac_offline.py write them).",
            prog=prog,
        )
    return runs


def read_run(run: str | Path) -> dict:
    """What a run directory holds, read once: ``dir``; ``cfg`` (its ``config.yaml``, unresolved) and
    ``config`` (the same, flat: ``{"optim.lr": ...}``); ``env`` (the env or dataset name), ``unit``
    (``"frames"`` for an online run, ``"updates"`` offline), ``method`` (``estimator.kind``), ``seed``;
    ``summary`` (``summary.json`` or ``None``), ``evaluations`` (the rows of ``evaluations.jsonl``) and
    ``scalars`` (``{metric: [(step, value)]}`` from ``logs/scalars/*.csv``)."""
    from omegaconf import OmegaConf

    run = Path(run)
    cfg = OmegaConf.to_container(OmegaConf.load(run / "config.yaml"), resolve=False)
    flat = flatten_config(cfg)
    summary_path, evals_path = run / "summary.json", run / "evaluations.jsonl"
    evaluations = []
    if evals_path.is_file():
        evaluations = [json.loads(line) for line in evals_path.read_text().splitlines() if line.strip()]
    return {
        "dir": run,
        "cfg": cfg,
        "config": flat,
        "env": str(flat.get("env.name") or flat.get("dataset.name") or "?"),
        "unit": "frames" if "collector" in cfg else "updates",
        "method": _method(flat),
        "seed": flat.get("seed"),
        "summary": json.loads(summary_path.read_text()) if summary_path.is_file() else None,
        "evaluations": evaluations,
        "scalars": read_scalars(run / "logs"),
    }


def _method(flat: Mapping) -> str:
    """What a run trains: the offline algorithm's label (``cql``, ``iql``, ``bc``, ``edac``, ``awac``,
    ``cql-atq`` ...: :meth:`~torchrl_atq.recipes.algorithms.base.OfflineAlgorithm.label`), else (the
    SAC-N backbone, the online recipe) the estimator kind."""
    algo = flat.get("algo.name")
    if algo in BASELINE_ALGOS:
        return get_algorithm(str(algo)).label(str(flat.get("estimator.kind", "sac")))
    return str(flat.get("estimator.kind", "?"))


def settings_of(config: Mapping, free: Iterable[str] = PLOT_FREE_KEYS) -> dict:
    """The entries of a flat ``config`` that are settings: every key not equal to or under one of
    ``free`` (:data:`PLOT_FREE_KEYS` by default; a study also frees its arms' ``estimator``)."""
    free = tuple(free)
    return {k: v for k, v in config.items() if not key_in(k, free)}
