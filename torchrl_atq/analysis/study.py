"""The CPU-scale evidence study: SAC vs ATQ vs matched plain QMC (and the online recipe's other
algorithms: TD3, DDPG, PPO, RPO), read from its run directories.

What ``python sota_scripts/study.py`` does (its docstring has the commands): :func:`aggregate` reads
finished runs (:func:`load_run`), checks that they form a study (:func:`check_runs`), computes the
rliable statistics (:func:`aggregates`: IQM and probability of improvement with bootstrap CIs,
performance profiles, curves; :func:`power_table`: the seeds a t-test would need) and writes the CSV,
``summary.md``, ``aggregates.json`` and the figures; :func:`save_records` copies a finished run's small
files for git; :func:`resume_commands` prints what finishes a stopped sweep.

An arm is the algorithm and the estimator (:func:`arm_label`): for ``algo=sac`` (a record without an
``algo`` key is one) the estimator's label (``sac``, ``atq``, ``qmc16``; prefixed by the loss for
``loss=crossq|tqc`` runs: ``crossq-atq``), else the algorithm's label in the online registry
(:data:`~torchrl_atq.recipes.algorithms.ONLINE_ALGORITHMS`: ``td3``, ``ddpg``, ``ppo``, ``rpo``). Arms may
differ only in the ``algo`` and ``estimator`` keys; every other setting (networks, batch, learning rates,
frames, the evaluation schedule's settings) is the same for all runs, and the runs of one arm share every
setting and their evaluation frames. The off-policy arms are evaluated at the same frames; an on-policy
arm (PPO, RPO: :attr:`~torchrl_atq.recipes.algorithms.Algorithm.on_policy`) trains on whole batches of
``algo.frames_per_batch`` frames and is evaluated at the first batch end at least
``eval.interval_frames`` after its last evaluation, so it has its own evaluation frames (2048-frame
batches over 50k frames and a 5k interval: 6144, 12288, ..., 49152) and ends at the last whole batch
(49,152 frames).

How arms on different grids compare: the AUC of a run is the trapezoid over its own evaluation frames
divided by their span, i.e. its mean evaluation return over training (:func:`eval_curve`). That is
defined for any grid, so the AUCs of arms on different grids are compared as they are, without
interpolating one onto the other. The final return is the run's last evaluation: for PPO / RPO the one
at the end of their last whole batch (49,152 of 50k frames; ``summary.md`` says so where the arms' last
evaluations differ). The mean curves and their CIs are per arm, on its own frames, and ``returns.png``
plots each arm on its own frames. The points per actor update are the SAC family's (its sampler's
``train/cum_points``): an arm without a sampler (TD3, DDPG, PPO, RPO) has ``None`` there (an empty CSV
cell, ``n/a`` in the summary), while an ``algo=sac`` run that did not log them is refused.

Examples:
    >>> _arm({"kind": "qmc", "base_level": 5}), _arm({"kind": "atq", "base_level": "adaptive"})
    ('qmc32', 'atq')
"""

from __future__ import annotations

import csv
import itertools
import json
import re
import shlex
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np
import yaml

from torchrl_atq.analysis.runs import BOOKKEEPING_KEYS, AnalysisError, read_run, record_path, settings_of
from torchrl_atq.analysis.runs import find_runs as _find_run_dirs
from torchrl_atq.recipes.run.relaunch import read_summary
from torchrl_atq.recipes.run.run_state import SKIPPED_RUN_PARTS

__all__ = [
    "COLUMNS",
    "STUDY_FREE_KEYS",
    "StudyError",
    "aggregate",
    "aggregates",
    "arm_label",
    "eval_curve",
    "check_runs",
    "find_runs",
    "improvement_intervals",
    "iqm_intervals",
    "load_run",
    "mean_curve_intervals",
    "power_table",
    "resume_commands",
    "save_records",
    "summary_markdown",
    "write_csv",
]

#: the columns of cpu_study.csv, in order
COLUMNS = (
    "env",
    "algo",
    "loss",
    "estimator",
    "arm",
    "seed",
    "frames",
    "updates",
    "final_eval_return",
    "auc_eval_return",
    "best_eval_return",
    "num_evals",
    "mean_points_per_update",
    "wall_s",
    "max_level",
    "beta",
    "base_level",
    "run_dir",
)
#: config keys that may differ between the arms of one study: the arm itself (``algo`` and ``estimator``)
#: and the bookkeeping (:data:`~torchrl_atq.analysis.runs.BOOKKEEPING_KEYS`)
STUDY_FREE_KEYS = ("algo", "estimator", *BOOKKEEPING_KEYS)
#: the keys of an arm: runs of one arm share them (and every other setting)
ARM_KEYS = ("algo", "estimator")
#: settings added to the online recipe after the committed study records were written, each with the value
#: that runs as those records did: a record without the key is compared as if it held that value, so a
#: new arm run with these values joins the old arms, and one with another value is refused naming the key.
#: Checkpoints have their own table (:data:`~torchrl_atq.recipes.config.ONLINE_METADATA_DEFAULTS`): it
#: holds ``algo.*`` keys, which a study reads as the arm instead (an ``algo.distribution`` default here
#: would give old SAC records a PPO and RPO setting that new SAC records lack)
RECORD_DEFAULTS = {
    "collector.num_envs": 1,
    "eval.num_envs": 1,
    "eval.video": False,
    "loss.name": "sac",
    "loss.policy_delay": 1,
    "optim.adam_betas": [0.9, 0.999],
    "compile.compile": False,  # the offline recipe's records from before it had a compile group
    "compile.compile_mode": "default",
    "compile.backend": "inductor",
    "compile.scope": "loss",
    "restart": False,
}
ONLINE_SCRIPT = "sota_scripts/atq_sac_online.py"
OFFLINE_SCRIPT = "sota_scripts/atq_sac_offline.py"


class StudyError(AnalysisError):
    """A refusal of ``study.py``: the message says what is wrong and what is accepted (exit status 2).

    Examples:
        >>> err = StudyError("only one arm (atq) in 5 runs")
        >>> str(err), err.code
        ('only one arm (atq) in 5 runs', 2)
    """

    def __init__(self, message: str, prog: str = "study.py") -> None:
        super().__init__(message, prog=prog)


# ---------------------------------------------------------------------------------------- reading


def find_runs(paths) -> list[Path]:
    """Run directories (``config.yaml`` beside ``checkpoints/``, ``evaluations.jsonl`` or
    ``summary.json``) under ``paths``; Hydra's ``.hydra/`` copies are skipped. Refuses a path that does
    not exist or holds no run."""
    return _find_run_dirs(
        paths, require=("checkpoints", "evaluations.jsonl", "summary.json"), prog="study.py", error=StudyError
    )


def _arm(est: dict) -> str:
    kind, b = est.get("kind"), est.get("base_level")
    if kind == "sac":
        return "sac"
    if b == "adaptive":
        return str(kind)
    if kind in ("qmc", "mc"):
        return f"{kind}{2 ** int(b)}"
    return f"{kind}-b{b}"


def online_algorithm(name: str, run=None):
    """The online registry's :class:`~torchrl_atq.recipes.algorithms.Algorithm` named ``name`` (a run's
    ``algo.name``); refuses a name this code does not register, naming the run and the accepted ones.

    Examples:
        >>> online_algorithm("td3").on_policy, online_algorithm("sac").accepts_estimator
        (False, True)
    """
    from torchrl_atq.recipes.algorithms import ONLINE_ALGORITHMS

    if name not in ONLINE_ALGORITHMS:
        where = f"run {str(run)!r}: " if run is not None else ""
        raise StudyError(
            f"{where}algo.name={name!r} is not an algorithm of the online recipe "
            f"(accepted: {', '.join(ONLINE_ALGORITHMS)}); the study reads runs of {ONLINE_SCRIPT}."
        )
    return ONLINE_ALGORITHMS[name]


def algo_name(cfg: dict) -> str:
    """A run config's ``algo.name``; ``sac`` for a record written before the ``algo`` group existed.

    Examples:
        >>> algo_name({"algo": {"name": "td3"}}), algo_name({"estimator": {"kind": "atq"}})
        ('td3', 'sac')
    """
    return str((cfg.get("algo") or {}).get("name", "sac"))


def arm_label(loss: str, est: dict, algo: str = "sac") -> str:
    """The arm of a run: for ``algo=sac`` the estimator's label (:func:`_arm`), prefixed by the loss for
    the rest of the SAC family (``loss=crossq``: ``crossq`` for its one-sample actor term, ``crossq-atq``);
    for another online algorithm its registry label (``td3``, ``ddpg``, ``ppo``, ``rpo``).

    Examples:
        >>> arm_label("sac", {"kind": "atq", "base_level": "adaptive"}), arm_label("crossq", {"kind": "sac"})
        ('atq', 'crossq')
        >>> arm_label("crossq", {"kind": "atq", "base_level": "adaptive"})
        'crossq-atq'
        >>> arm_label("sac", {"kind": "sac", "base_level": 0}, algo="td3")
        'td3'
    """
    if algo != "sac":
        return online_algorithm(algo).label(str(est.get("kind", "sac")))
    if loss == "sac":
        return _arm(est)
    return loss if est.get("kind") == "sac" else f"{loss}-{_arm(est)}"


def _last_at_or_before(series, step):
    rows = [v for s, v in series if s <= step]
    return rows[-1] if rows else None


#: the small files of a run that are its record (what ``study.py records`` copies and git keeps): the
#: settings, the summary (final counters and wall time), the evaluations and the CSV scalars
RECORD_FILES = ("config.yaml", "summary.json", "evaluations.jsonl", ".hydra/overrides.yaml")


def run_length(record: dict) -> tuple[str, int, str]:
    """``(unit, total, script)`` of a run (``record`` is :func:`~torchrl_atq.analysis.runs.read_run`'s):
    an online run counts ``frames`` up to ``collector.total_frames`` (an on-policy algorithm up to its
    last whole batch of ``algo.frames_per_batch`` frames), an offline run ``updates`` up to
    ``optim.num_updates``.

    Examples:
        >>> run_length({"unit": "updates", "cfg": {"optim": {"num_updates": 500}}})
        ('updates', 500, 'sota_scripts/atq_sac_offline.py')
        >>> run_length({"unit": "frames", "cfg": {"collector": {"total_frames": 50_000},
        ...     "algo": {"name": "ppo", "frames_per_batch": 2048}}})
        ('frames', 49152, 'sota_scripts/atq_sac_online.py')
    """
    if record["unit"] == "frames":
        cfg = record["cfg"]
        total = int(cfg["collector"]["total_frames"])
        if online_algorithm(algo_name(cfg), record.get("dir")).on_policy:
            batch = int(cfg["algo"]["frames_per_batch"])
            total = total // batch * batch  # the run trains on whole batches
        return "frames", total, ONLINE_SCRIPT
    return "updates", int(record["cfg"]["optim"]["num_updates"]), OFFLINE_SCRIPT


def _checkpoint_step(run: Path, unit: str = "frames") -> int | None:
    """The ``unit`` counter (frames or updates) of the run's latest checkpoint, ``None`` without a readable one."""
    from torchrl_atq.recipes.run.checkpoint import CheckpointError, read_manifest

    try:
        return int(read_manifest(run)["counters"][unit])
    except (CheckpointError, KeyError):
        return None


def _checkpoint_final(run: Path, total: int) -> bool:
    """Whether the run's latest checkpoint holds its finished run of ``total`` steps
    (:func:`~torchrl_atq.recipes.run.run_state.checkpoint_is_final`)."""
    from torchrl_atq.recipes.run.checkpoint import read_manifest
    from torchrl_atq.recipes.run.run_state import checkpoint_is_final

    return checkpoint_is_final(read_manifest(run), total)


def _finished_record(record: dict, total: int, unit: str = "frames"):
    """``(counters, evaluations)`` from a finished run's ``summary.json`` and ``evaluations.jsonl``
    (``record`` is :func:`~torchrl_atq.analysis.runs.read_run`'s), or ``None`` if the run has no finished
    summary at ``total`` ``unit`` (frames online, updates offline), or a checkpoint at another step than
    the summary's (a run rewound or continued since: then its latest checkpoint counts)."""
    run, summary = record["dir"], record["summary"]
    if summary is None or not summary.get("finished") or int(summary.get(unit, 0)) < total:
        return None
    if not (run / "evaluations.jsonl").is_file():
        raise StudyError(
            f"run {str(run)!r} has a finished summary.json but no evaluations.jsonl: copy the "
            f"whole record ({', '.join(RECORD_FILES)}, logs/scalars/*.csv)."
        )
    evals = record["evaluations"]
    evals = [e for e in evals if "return" in e and unit in e and int(e[unit]) <= int(summary[unit])]
    counters = {"updates": int(summary["updates"]), "elapsed_s": float(summary["elapsed_s"])}
    if unit == "frames":
        counters = {"frames": int(summary["frames"]), **counters}
    if (run / "checkpoints").is_dir() and _checkpoint_step(run, unit) not in (None, counters[unit]):
        return None
    return counters, evals


def eval_curve(run: Path, evals: list[dict], step_key: str, value_key: str, *, too_few: str, values_name: str):
    """``(steps, values, area)`` of a run's evaluation curve (``step_key`` against ``value_key`` of each
    evaluation row): the area is the trapezoid over the steps divided by their span, i.e. the mean value
    over training. Refuses fewer than two evaluations (``too_few`` ends that message) and non-finite
    values (named ``values_name``).

    Examples:
        >>> eval_curve(Path("r"), [{"t": 0, "v": 0.0}, {"t": 10, "v": 2.0}], "t", "v", too_few=".", values_name="v")[2]
        1.0
    """
    if len(evals) < 2:
        raise StudyError(f"run {str(run)!r} has {len(evals)} evaluation(s){too_few}")
    steps = np.array([float(e[step_key]) for e in evals])
    values = np.array([float(e[value_key]) for e in evals])
    if not np.all(np.isfinite(values)):
        raise StudyError(f"run {str(run)!r} has non-finite {values_name}: {values.tolist()}.")
    area = np.trapezoid if hasattr(np, "trapezoid") else np.trapz
    return steps, values, float(area(values, steps) / (steps[-1] - steps[0]))


def load_run(run: Path) -> dict:
    """One run's identity, settings, evaluation history and counters (see the module docstring).

    A finished run is read from its record (``summary.json``, ``evaluations.jsonl``, the CSV logs), so
    a copy of those files alone (``study.py records``) aggregates to the same numbers; an unfinished run
    is read from its latest checkpoint and refused."""
    from torchrl_atq.recipes.run.checkpoint import CheckpointError, read_manifest

    run = Path(run)
    if not (run / "config.yaml").is_file():
        raise StudyError(f"{str(run)!r} has no config.yaml: not a run directory of {ONLINE_SCRIPT}.")
    rec = read_run(run)
    cfg = rec["cfg"]
    if "collector" not in cfg or "estimator" not in cfg or "env" not in cfg:
        raise StudyError(
            f"{str(run / 'config.yaml')!r} is not an online-recipe config (no collector / "
            f"estimator / env section): the study reads runs of {ONLINE_SCRIPT}."
        )
    algo = algo_name(cfg)
    algorithm = online_algorithm(algo, run)
    total = run_length(rec)[1]
    record = _finished_record(rec, total)
    if record is not None:  # a finished run's own record (also all that a committed copy holds)
        counters, evals = record
    else:
        try:
            manifest = read_manifest(run)
        except CheckpointError as err:
            raise StudyError(
                f"run {str(run)!r} has neither a finished summary.json nor a readable checkpoint "
                f"({err}); the study reads the final counters and evaluations from one of them. "
                "Rerun or resume that run."
            ) from None
        counters = manifest.get("counters", {})
        if counters.get("version") != 1 or counters.get("unit") != "frames":
            raise StudyError(
                f"run {str(run)!r}: its checkpoint's counters {sorted(counters)} are not an online "
                "run state of version 1 (written by an older recipe?); rerun it with this code."
            )
        if int(counters["frames"]) < total:
            of = f"collector.total_frames={cfg['collector']['total_frames']}"
            if total != int(cfg["collector"]["total_frames"]):
                of += f" (its last whole batch: {total})"
            raise StudyError(
                f"run {str(run)!r} is unfinished: its latest checkpoint is at {counters['frames']} of "
                f"{of} frames. Continue it first (python sota_scripts/study.py resume "
                f"<sweep dir> prints the command), or leave it out."
            )
        evals = [e for e in counters.get("evaluations", []) if "return" in e and "frames" in e]
    frames, returns, auc = eval_curve(
        run,
        evals,
        "frames",
        "return",
        too_few="; the area under the return curve needs at least 2 (eval.interval_frames > 0).",
        values_name="evaluation returns",
    )
    scalars = rec["scalars"]
    step = int(counters["frames"])
    cum, upd = scalars.get("train_cum_points", []), scalars.get("train_updates", [])
    c, u = _last_at_or_before(cum, step), _last_at_or_before(upd, step)
    if algorithm.accepts_estimator and (c is None or not u):  # the SAC family's sampler counts its points
        raise StudyError(
            f"run {str(run)!r} (algo={algo}) logged no train/cum_points and train/updates up to frame {step} "
            "(logs/scalars/*.csv; logger.backend must be csv)."
        )
    points = float(c) / float(u) if algorithm.accepts_estimator else None  # no sampler: no points
    est = cfg["estimator"]
    flat = {**RECORD_DEFAULTS, **rec["config"]}  # a key the record predates: the value it ran with
    loss_name = str((cfg.get("loss") or {}).get("name", "sac"))
    arm_settings = {k: v for k, v in flat.items() if k.split(".")[0] in ARM_KEYS}
    arm_settings.setdefault("algo.name", algo)  # a record without the algo group: SAC
    return {
        "dir": run,
        "env": str(cfg["env"]["name"]),
        "algo": algo,
        "on_policy": algorithm.on_policy,
        "estimator": str(est["kind"]),
        "loss": loss_name,
        "arm": arm_label(loss_name, est, algo),
        "seed": int(cfg["seed"]),
        "frames": step,
        "updates": int(counters["updates"]),
        "final_eval_return": float(returns[-1]),
        "auc_eval_return": auc,
        "best_eval_return": float(returns.max()),
        "num_evals": len(evals),
        "mean_points_per_update": points,
        "wall_s": float(counters["elapsed_s"]),
        "max_level": est.get("max_level"),
        "beta": est.get("beta"),
        "base_level": est.get("base_level"),
        "eval_frames": frames,
        "eval_returns": returns,
        "points": [(s, v) for s, v in scalars.get("train_num_points", []) if s <= step],
        "base_levels": [(s, v) for s, v in scalars.get("train_base_level", []) if s <= step],
        "alphas": [(s, v) for s, v in scalars.get("train_alpha", []) if s <= step],
        "entropies": [(s, v) for s, v in scalars.get("train_entropy", []) if s <= step],
        "settings": settings_of(flat, STUDY_FREE_KEYS),
        "arm_settings": arm_settings,
    }


def _frames(run: dict) -> list[int]:
    return run["eval_frames"].astype(int).tolist()


def check_runs(runs: list[dict]) -> dict[str, list[dict]]:
    """``{arm: runs sorted by seed}``; refuses mixed envs, duplicate seeds, runs that differ in more than
    the algorithm and the estimator, an arm whose runs differ in any setting or in their evaluation
    frames, off-policy arms evaluated at different frames (an on-policy arm has its own: see the module
    docstring), and fewer than two arms."""
    envs = sorted({r["env"] for r in runs})
    if len(envs) > 1:
        per = {e: [str(r["dir"]) for r in runs if r["env"] == e][:3] for e in envs}
        raise StudyError(
            f"runs of {len(envs)} environments ({', '.join(envs)}): aggregate one task per call "
            f"(the bootstrap and the profiles are per task). Runs, e.g.: {per}."
        )
    arms = defaultdict(list)
    for r in runs:
        arms[r["arm"]].append(r)
    for arm, members in arms.items():
        seeds = defaultdict(list)
        for r in members:
            seeds[r["seed"]].append(str(r["dir"]))
        dup = {s: d for s, d in seeds.items() if len(d) > 1}
        if dup:
            raise StudyError(
                f"arm {arm!r} has several runs with the same seed: {dup}. Each seed counts once: pass one run per seed."
            )
        ref = members[0]
        for r in members[1:]:
            diff = sorted(
                k
                for k in set(ref["arm_settings"]) | set(r["arm_settings"])
                if ref["arm_settings"].get(k) != r["arm_settings"].get(k)
            )
            if diff:
                raise StudyError(
                    f"runs of arm {arm!r} differ in {', '.join(diff)}: {ref['dir']} and {r['dir']}. "
                    "One arm is one algorithm and estimator setting."
                )
        members.sort(key=lambda r: r["seed"])
    ref = runs[0]
    for r in runs[1:]:
        diff = sorted(
            k for k in set(ref["settings"]) | set(r["settings"]) if ref["settings"].get(k) != r["settings"].get(k)
        )
        if diff:
            shown = ", ".join(f"{k}: {ref['settings'].get(k)!r} vs {r['settings'].get(k)!r}" for k in diff[:6])
            raise StudyError(
                f"the runs differ in more than the algorithm and the estimator ({shown}"
                f"{', ...' if len(diff) > 6 else ''}): {ref['dir']} and {r['dir']}. Every arm of the study must "
                "share networks, batch, learning rates, frames and the evaluation schedule (an algorithm's own "
                "settings are its algo.* keys)."
            )
    for arm, members in arms.items():  # one arm, one evaluation grid
        for r in members[1:]:
            if not np.array_equal(members[0]["eval_frames"], r["eval_frames"]):
                raise StudyError(
                    f"{members[0]['dir']} and {r['dir']} (arm {arm!r}) were evaluated at different frames "
                    f"({_frames(members[0])} vs {_frames(r)}): the runs of one arm share their evaluation frames."
                )
    off_policy = [r for r in runs if not r["on_policy"]]
    for r in off_policy[1:]:  # the off-policy arms share one grid; an on-policy arm ends its batches on its own
        if not np.array_equal(off_policy[0]["eval_frames"], r["eval_frames"]):
            raise StudyError(
                f"{off_policy[0]['dir']} and {r['dir']} were evaluated at different frames "
                f"({_frames(off_policy[0])} vs {_frames(r)}): the off-policy arms share their evaluation frames "
                "(only an on-policy algorithm's arm, evaluated at its batch ends, has its own)."
            )
    if len(arms) < 2:
        others = ", ".join(a for a in _online_names() if a != "sac")
        raise StudyError(
            f"only one arm ({', '.join(arms)}) in {len(runs)} runs: a comparison needs at least two "
            f"(the study's arms: sac, atq, qmc<n>, and the other online algorithms: {others})."
        )
    return dict(sorted(arms.items(), key=lambda kv: _arm_order(kv[1][0])))


_ARM_ORDER = {"sac": 0, "atq": 1, "qmc": 2}


def _online_names() -> list[str]:
    from torchrl_atq.recipes.algorithms import ONLINE_ALGORITHMS

    return list(ONLINE_ALGORITHMS)


def _arm_order(run: dict) -> tuple:
    """Where a run's arm goes in tables and figures: the SAC family first (sac, atq, qmc, then the other
    estimators), then the other algorithms in the online registry's order."""
    names = _online_names()
    algo = names.index(run["algo"]) if run["algo"] in names else len(names)
    return (algo, _ARM_ORDER.get(run["estimator"], 9), run["arm"])


# ---------------------------------------------------------------------------------------- statistics
def _import_rliable():
    try:
        from rliable import library as rly
        from rliable import metrics
    except ImportError as err:
        raise StudyError(
            f"rliable could not be imported ({err}). Install the study extra: pip install "
            "'torchrl-atq[study]' (rliable; its dependency arch needs pandas<3)."
        ) from None
    return rly, metrics


def _seeded(seed: int):
    """A RandomState for rliable, with numpy's global RNG seeded too: rliable 1.2's StratifiedBootstrap
    draws its resamples from the global RNG (np.random.choice) and ignores the random_state it is given,
    so the same seed then gives the same CIs."""
    import warnings

    warnings.filterwarnings("ignore", message="random_state is deprecated", category=FutureWarning)  # arch, via rliable
    np.random.seed(seed)
    return np.random.RandomState(seed)


def iqm_intervals(scores: dict[str, list[float]], reps: int, seed: int) -> dict[str, dict]:
    """rliable's IQM of each arm's scores (one per run) with its 95% stratified-bootstrap CI:
    ``{arm: {"iqm", "lo", "hi", "values"}}``.

    Examples:
        >>> out = iqm_intervals({"a": [1.0, 2.0, 3.0, 4.0], "b": [0.0, 0.0, 1.0, 9.0]}, reps=200, seed=0)
        >>> out["a"]["iqm"], out["b"]["iqm"]  # the mean of the middle half of the runs
        (2.5, 0.5)
        >>> out["a"]["lo"] <= 2.5 <= out["a"]["hi"]
        True
    """
    rly, metrics = _import_rliable()
    arrays = {a: np.asarray(v, dtype=float).reshape(-1, 1) for a, v in scores.items()}
    point, ci = rly.get_interval_estimates(
        arrays, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=reps, random_state=_seeded(seed)
    )
    return {
        a: {"iqm": float(point[a][0]), "lo": float(ci[a][0, 0]), "hi": float(ci[a][1, 0]), "values": list(scores[a])}
        for a in scores
    }


def improvement_intervals(pairs: dict[str, tuple], reps: int, seed: int) -> dict[str, dict]:
    """rliable's probability of improvement ``P(X > Y)`` for each ``{name: (x scores, y scores)}`` with
    its 95% CI: ``{name: {"p", "lo", "hi"}}``."""
    rly, metrics = _import_rliable()
    arrays = {
        k: (np.asarray(x, dtype=float).reshape(-1, 1), np.asarray(y, dtype=float).reshape(-1, 1))
        for k, (x, y) in pairs.items()
    }
    point, ci = rly.get_interval_estimates(
        arrays,
        lambda x, y: np.array([metrics.probability_of_improvement(x, y)]),
        reps=reps,
        random_state=_seeded(seed),
    )
    return {k: {"p": float(point[k][0]), "lo": float(ci[k][0, 0]), "hi": float(ci[k][1, 0])} for k in pairs}


def mean_curve_intervals(curves: dict[str, np.ndarray], reps: int, seed: int) -> dict[str, dict]:
    """The mean over runs at every evaluation with its 95% CI, for each arm's ``runs x evaluations``
    array: ``{arm: {"mean", "lo", "hi"}}`` (lists over the evaluations)."""
    rly, metrics = _import_rliable()
    arrays = {a: np.asarray(c, dtype=float)[:, None, :] for a, c in curves.items()}  # runs x 1 x evals
    point, ci = rly.get_interval_estimates(
        arrays,
        lambda s: np.array([metrics.aggregate_mean(s[..., j]) for j in range(s.shape[-1])]),
        reps=reps,
        random_state=_seeded(seed),
    )
    return {a: {"mean": point[a].tolist(), "lo": ci[a][0].tolist(), "hi": ci[a][1].tolist()} for a in curves}


def aggregates(arms: dict[str, list[dict]], reps: int, seed: int) -> dict:
    """rliable's IQM (final, AUC) with 95% CIs per arm, probabilities of improvement of ATQ (else of
    the first arm) over every other arm, performance profiles and the per-evaluation mean curves (each
    arm's on its own evaluation frames)."""
    rly, _ = _import_rliable()
    out = {"reps": reps, "confidence": 0.95, "arms": {}, "improvement": {}, "profiles": {}, "curves": {}}
    for column in ("final_eval_return", "auc_eval_return"):
        for a, v in iqm_intervals({a: [r[column] for r in runs] for a, runs in arms.items()}, reps, seed).items():
            out["arms"].setdefault(a, {})[column] = v
    names = list(arms)
    # atq, crossq-atq, ...: the SAC family with the ATQ actor term
    base = next((a for a in names if arms[a][0]["estimator"] == "atq" and arms[a][0]["algo"] == "sac"), names[0])
    for column in ("final_eval_return", "auc_eval_return"):
        pairs = {
            f"{base}>{o}": ([r[column] for r in arms[base]], [r[column] for r in arms[o]]) for o in names if o != base
        }
        for k, v in improvement_intervals(pairs, reps, seed).items():
            out["improvement"].setdefault(k, {})[column] = v
    finals = {a: np.array([[r["final_eval_return"]] for r in runs]) for a, runs in arms.items()}
    lo = min(float(v.min()) for v in finals.values())
    hi = max(float(v.max()) for v in finals.values())
    taus = np.linspace(lo, hi if hi > lo else lo + 1.0, 81)
    _seeded(seed)  # the profiles' bootstrap draws from the global RNG as well
    profiles, profile_cis = rly.create_performance_profile(finals, taus, reps=reps)
    out["profiles"] = {
        "tau": taus.tolist(),
        **{
            a: {"fraction": profiles[a].tolist(), "lo": profile_cis[a][0].tolist(), "hi": profile_cis[a][1].tolist()}
            for a in arms
        },
    }
    frames = next(iter(arms.values()))[0]["eval_frames"]
    curves = mean_curve_intervals(
        {a: np.array([r["eval_returns"] for r in runs]) for a, runs in arms.items()}, reps, seed
    )
    # each arm on its own evaluation frames; "frames" at the top: the first arm's (the off-policy grid)
    out["curves"] = {
        "frames": frames.tolist(),
        **{a: {"frames": arms[a][0]["eval_frames"].tolist(), **c} for a, c in curves.items()},
    }
    out["power"] = power_table(arms, base)
    out["diagnostics"] = {
        a: {key: _series_summary([r[key] for r in runs]) for key in ("alphas", "entropies")} for a, runs in arms.items()
    }
    return out


def power_table(
    arms: dict[str, list[dict]],
    base: str,
    power: float = 0.8,
    alpha: float = 0.05,
    columns: tuple[str, ...] = ("final_eval_return", "auc_eval_return"),
) -> dict:
    """Per comparison ``base>other`` and column: the measured difference of means, the pooled sd over
    seeds and the seeds per arm a two-sided t-test would need to detect that difference with
    ``power`` (:func:`torchrl_atq.analysis.seeds_for_power`; ``None``: no difference or no spread)."""
    from torchrl_atq.analysis import seeds_for_power

    table = {}
    for other in arms:
        if other == base:
            continue
        for column in columns:
            x = np.array([r[column] for r in arms[base]])
            y = np.array([r[column] for r in arms[other]])
            delta = float(x.mean() - y.mean())
            sd = float(np.sqrt((x.var(ddof=1) + y.var(ddof=1)) / 2)) if min(len(x), len(y)) > 1 else float("nan")
            seeds = seeds_for_power(delta, sd, power, alpha) if np.isfinite(sd) and sd > 0 else None
            table.setdefault(f"{base}>{other}", {})[column] = {
                "delta": delta,
                "pooled_sd": sd,
                "effect_size": delta / sd if sd and np.isfinite(sd) else None,
                "seeds_per_arm": seeds,
                "power": power,
                "alpha": alpha,
            }
    return table


def _series_summary(series: list[list[tuple]]) -> dict:
    """Mean over runs of the first, the mean and the last logged value of a per-run series."""
    series = [s for s in series if s]
    if not series:
        return {}
    return {
        "first": float(np.mean([s[0][1] for s in series])),
        "mean": float(np.mean([np.mean([v for _, v in s]) for s in series])),
        "last": float(np.mean([s[-1][1] for s in series])),
    }


def _mean_points(runs: list[dict]) -> str:
    """The arm's mean points per update for the summary, ``n/a`` for an arm without a sampler."""
    points = [r["mean_points_per_update"] for r in runs if r["mean_points_per_update"] is not None]
    return f"{np.mean(points):.2f}" if points else "n/a"


def _overlap(a: dict, b: dict) -> bool:
    return a["lo"] <= b["hi"] and b["lo"] <= a["hi"]


def summary_markdown(env: str, arms: dict[str, list[dict]], agg: dict) -> str:
    lines = [
        f"# CPU-scale study: {env}",
        "",
        f"{sum(len(r) for r in arms.values())} runs; IQM and probability of improvement with "
        f"95% stratified-bootstrap CIs (rliable, {agg['reps']} resamples, over runs). AUC: mean eval return "
        "over training (trapezoid over the evaluations / their frame span).",
        "",
    ]
    last = {a: int(runs[0]["eval_frames"][-1]) for a, runs in arms.items()}
    if len(set(last.values())) > 1 or any(runs[0]["on_policy"] for runs in arms.values()):
        at = ", ".join(f"{a} at {f}" for a, f in last.items())
        lines += [
            "Final eval return: each run's last evaluation, at the frames its arm ends on "
            f"({at}); an on-policy arm trains on whole batches and ends at its last whole one. AUC over each "
            "arm's own evaluation frames (defined for any grid: the mean return over training).",
            "",
        ]
    fewest = min(len(r) for r in arms.values())
    if fewest < 5:
        lines += [
            f"**Only {fewest} seed(s) in the smallest arm: a bootstrap over so few runs cannot be wider than "
            "their spread, so these CIs understate the uncertainty; the study asks for 5 seeds per arm.**",
            "",
        ]
    lines += [
        "| arm | seeds | frames | IQM final eval return [95% CI] | IQM AUC eval return [95% CI] | "
        "mean points / update | wall s per run (mean) |",
        "|---|---|---|---|---|---|---|",
    ]
    for a, runs in arms.items():
        f, u = agg["arms"][a]["final_eval_return"], agg["arms"][a]["auc_eval_return"]
        lines.append(
            f"| {a} | {', '.join(str(r['seed']) for r in runs)} | {runs[0]['frames']} | {f['iqm']:.1f} "
            f"[{f['lo']:.1f}, {f['hi']:.1f}] | {u['iqm']:.1f} [{u['lo']:.1f}, {u['hi']:.1f}] | "
            f"{_mean_points(runs)} | {np.mean([r['wall_s'] for r in runs]):.0f} |"
        )
    lines += ["", "| comparison | P(improvement), final [95% CI] | P(improvement), AUC [95% CI] |", "|---|---|---|"]
    for k, v in agg["improvement"].items():
        f, u = v["final_eval_return"], v["auc_eval_return"]
        lines.append(
            f"| {k.replace('>', ' > ')} | {f['p']:.2f} [{f['lo']:.2f}, {f['hi']:.2f}] | "
            f"{u['p']:.2f} [{u['lo']:.2f}, {u['hi']:.2f}] |"
        )
    lines += ["", "Which differences are inside the CIs:", ""]
    names = list(arms)
    for column, label in (("final_eval_return", "final"), ("auc_eval_return", "AUC")):
        for a, b in itertools.combinations(names, 2):
            x, y = agg["arms"][a][column], agg["arms"][b][column]
            if _overlap(x, y):
                lines.append(
                    f"- IQM {label}: {a} {x['iqm']:.1f} vs {b} {y['iqm']:.1f}: the 95% CIs overlap "
                    "(inside the CIs: not distinguishable at these seeds)."
                )
            else:
                hi_arm = a if x["iqm"] > y["iqm"] else b
                lines.append(
                    f"- IQM {label}: {a} {x['iqm']:.1f} vs {b} {y['iqm']:.1f}: the 95% CIs are disjoint "
                    f"({hi_arm} higher)."
                )
        for k, v in agg["improvement"].items():
            p = v[column]
            verdict = (
                "its CI contains 0.5: no evidence either way"
                if p["lo"] <= 0.5 <= p["hi"]
                else f"its CI excludes 0.5 ({'above' if p['lo'] > 0.5 else 'below'})"
            )
            lines.append(
                f"- P({k.replace('>', ' > ')}), {label}: {p['p']:.2f} [{p['lo']:.2f}, {p['hi']:.2f}], {verdict}."
            )
    lines += [
        "",
        "Seeds per arm that a two-sided t-test (alpha 0.05, power 0.8) would need to detect the measured "
        "difference of means at the measured spread (a planning number, not evidence):",
        "",
        "| comparison | column | difference of means | pooled sd | effect size | seeds per arm |",
        "|---|---|---|---|---|---|",
    ]
    for k, v in agg["power"].items():
        for column, label in (("final_eval_return", "final"), ("auc_eval_return", "AUC")):
            p = v[column]
            es = "n/a" if p["effect_size"] is None else f"{p['effect_size']:.2f}"
            n = "n/a" if p["seeds_per_arm"] is None else str(p["seeds_per_arm"])
            lines.append(
                f"| {k.replace('>', ' - ')} | {label} | {p['delta']:.1f} | {p['pooled_sd']:.1f} | {es} | {n} |"
            )
    lines += [
        "",
        "Temperature and policy entropy (mean over seeds of the first, mean and last logged value):",
        "",
        "| arm | alpha first / mean / last | entropy first / mean / last |",
        "|---|---|---|",
    ]
    for a in arms:
        d = agg["diagnostics"][a]
        cells = [
            " / ".join(f"{d[key][k]:.3g}" for k in ("first", "mean", "last")) if d[key] else "n/a"
            for key in ("alphas", "entropies")
        ]
        lines.append(f"| {a} | {cells[0]} | {cells[1]} |")
    lines += [
        "",
        "Figures: returns.png (mean eval return, 95% CI bands), points.png (points per update and base "
        "level over training), diagnostics.png (alpha and entropy over training), wall.png (wall clock per "
        "arm), profiles.png (performance profiles, final return).",
        "",
    ]
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------- figures
def plot_all(env: str, arms: dict[str, list[dict]], agg: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    colors = {a: f"C{i}" for i, a in enumerate(arms)}

    fig, ax = plt.subplots(figsize=(6, 4))
    for a in arms:  # each arm on its own evaluation frames
        c = agg["curves"][a]
        x = np.array(c["frames"])
        ax.plot(x, c["mean"], color=colors[a], label=f"{a} ({len(arms[a])} seeds)")
        ax.fill_between(x, c["lo"], c["hi"], color=colors[a], alpha=0.2)
    ax.set(title=f"{env}: eval return (mean, 95% CI)", xlabel="frames", ylabel="eval return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(out / "returns.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    def plot_series(ax, key):
        for a, runs in arms.items():
            series = [dict(r[key]) for r in runs if r[key]]
            if not series:
                continue
            steps = sorted(set.intersection(*(set(s) for s in series)))
            y = np.array([[s[t] for t in steps] for s in series])
            ax.plot(
                steps,
                y.mean(0),
                color=colors[a],
                label=f"{a} ({len(series)} seeds)",
                linestyle="--" if runs[0]["base_level"] != "adaptive" else "-",
            )
            ax.fill_between(steps, y.min(0), y.max(0), color=colors[a], alpha=0.2)

    def save(fig, axes, name):
        for ax in axes:
            ax.grid(alpha=0.3)
            if ax.lines:
                ax.legend(fontsize=8)
        fig.tight_layout()
        written.append(out / name)
        fig.savefig(written[-1], dpi=110)
        plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    plot_series(axes[0], "points")
    plot_series(axes[1], "base_levels")
    axes[0].set(title=f"{env}: points evaluated per actor update", xlabel="frames", ylabel="points (log2 axis)")
    axes[0].set_yscale("log", base=2)
    axes[1].set(title=f"{env}: base level b (eq. 11)", xlabel="frames", ylabel="b")
    save(fig, axes, "points.png")

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    plot_series(axes[0], "alphas")
    plot_series(axes[1], "entropies")
    axes[0].set(title=f"{env}: temperature alpha (mean, min-max band)", xlabel="frames", ylabel="alpha (log axis)")
    axes[0].set_yscale("log")
    axes[1].set(title=f"{env}: policy entropy estimate", xlabel="frames", ylabel="entropy")
    save(fig, axes, "diagnostics.png")

    fig, ax = plt.subplots(figsize=(5, 4))
    for i, (a, runs) in enumerate(arms.items()):
        walls = [r["wall_s"] for r in runs]
        ax.bar(i, np.mean(walls), color=colors[a], alpha=0.6)
        ax.scatter([i] * len(walls), walls, color="k", s=12, zorder=3)
    ax.set_xticks(range(len(arms)), list(arms))
    ax.set(title=f"{env}: wall clock per run (bar: mean; dots: seeds)", ylabel="seconds")
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    written.append(out / "wall.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)

    from rliable import plot_utils

    fig, ax = plt.subplots(figsize=(6, 4))
    taus = np.array(agg["profiles"]["tau"])
    plot_utils.plot_performance_profiles(
        {a: np.array(agg["profiles"][a]["fraction"]) for a in arms},
        taus,
        performance_profile_cis={
            a: (np.array(agg["profiles"][a]["lo"]), np.array(agg["profiles"][a]["hi"])) for a in arms
        },
        colors=colors,
        ax=ax,
        xlabel=r"final eval return $\tau$",
        ylabel=r"fraction of runs with return $> \tau$",
        labelsize="medium",
        ticklabelsize="small",
    )
    ax.legend([plt.Line2D([], [], color=colors[a]) for a in arms], list(arms), fontsize=8)
    ax.set_title(f"{env}: performance profiles")
    fig.tight_layout()
    written.append(out / "profiles.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written


# ---------------------------------------------------------------------------------------- outputs
def _slug(env: str) -> str:
    return "".join(ch if ch.isalnum() else "_" for ch in env)


def write_csv(path: Path, runs: list[dict], env: str) -> int:
    """Write this env's rows into ``path``, keeping the rows of other envs already there (a file written
    before the ``loss`` or ``algo`` column existed: its rows are SAC's)."""
    kept = []
    if path.is_file():
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames is None or not set(COLUMNS) - {"loss", "algo"} <= set(reader.fieldnames):
                raise StudyError(
                    f"{str(path)!r} exists but is not a study CSV (columns {reader.fieldnames}); "
                    "move it away or pass another --out."
                )
            kept = [{"loss": "sac", "algo": "sac", **row} for row in reader if row["env"] != env]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS)
        w.writeheader()
        w.writerows(kept)
        for r in sorted(runs, key=lambda r: (*_arm_order(r), r["seed"])):
            w.writerow({c: (record_path(r["dir"]) if c == "run_dir" else r[c]) for c in COLUMNS})
    return len(kept) + len(runs)


def aggregate(paths, out: Path, reps: int = 2000, seed: int = 0, csv_name: str = "cpu_study.csv") -> dict:
    """Read, check, aggregate and write (see the module docstring); returns the aggregates. ``csv_name``:
    the study's CSV under ``out`` (``crossq_study.csv`` for the CrossQ study); its stem names the
    folder of the summary and figures (``<stem>_<env>/``)."""
    if reps < 100:
        raise StudyError(f"--reps must be >= 100 bootstrap resamples, got {reps}.")
    runs = [load_run(r) for r in find_runs(paths)]
    arms = check_runs(runs)
    env = runs[0]["env"]
    agg = aggregates(arms, reps, seed)
    out = Path(out)
    if not csv_name.endswith(".csv") or "/" in csv_name:
        raise StudyError(f"--csv must be a file name ending in .csv, got {csv_name!r}.")
    sub = out / f"{csv_name[: -len('.csv')]}_{_slug(env)}"
    sub.mkdir(parents=True, exist_ok=True)
    n_rows = write_csv(out / csv_name, runs, env)
    (sub / "aggregates.json").write_text(json.dumps({"env": env, **agg}, indent=1))
    text = summary_markdown(env, arms, agg)
    (sub / "summary.md").write_text(text)
    figures = plot_all(env, arms, agg, sub)
    print(text)
    print(
        f"{len(runs)} runs of {env} -> {out / csv_name} ({n_rows} rows), {sub}/: summary.md, "
        f"aggregates.json, {', '.join(p.name for p in figures)}"
    )
    return {"env": env, **agg, "figures": [str(p) for p in figures]}


# ---------------------------------------------------------------------------------------- records
def save_records(sweep: Path, out: Path) -> list[Path]:
    """Copy the record of every finished run under ``sweep`` (:data:`RECORD_FILES` and
    ``logs/scalars/*.csv``; never checkpoints or buffers) to ``out/<sweep name>/<run>/``, with the
    sweep's ``multirun.yaml`` and a ``provenance.json`` (source dir, git commit of the code that ran).
    Unfinished runs are skipped (named on stderr); copying again refreshes the copies."""
    import shutil

    sweep, out = Path(sweep), Path(out)
    if not sweep.is_dir():
        raise StudyError(f"{str(sweep)!r} is not a directory (give the sweep directory of the study).")
    dest_root = out / sweep.name
    copied = []
    for run in find_runs([sweep]):
        rec = read_run(run)
        unit, total, _ = run_length(rec)
        if _finished_record(rec, total, unit) is None:
            print(f"study.py records: {run} is not finished yet; skipped", file=sys.stderr)
            continue
        dest = dest_root / run.relative_to(sweep)
        for name in RECORD_FILES:
            if (run / name).is_file():
                (dest / name).parent.mkdir(parents=True, exist_ok=True)
                shutil.copy2(run / name, dest / name)
        _relocate_summary(dest / "summary.json", dest)
        for csv_file in sorted((run / "logs" / "scalars").glob("*.csv")):
            (dest / "logs" / "scalars").mkdir(parents=True, exist_ok=True)
            shutil.copy2(csv_file, dest / "logs" / "scalars" / csv_file.name)
        copied.append(dest)
    if copied:
        if (sweep / "multirun.yaml").is_file():
            (dest_root / "multirun.yaml").write_text(_relocate_multirun((sweep / "multirun.yaml").read_text(), sweep))
        (dest_root / "provenance.json").write_text(json.dumps(_provenance(sweep, dest_root, copied), indent=1) + "\n")
    return copied


def _relocate_multirun(text: str, sweep: Path) -> str:
    """Hydra's ``multirun.yaml`` of a sweep without the machine's paths: the sweep dir as the provenance
    names it (also where the sweep dir was moved after its launch: the ``hydra.sweep.dir`` it recorded),
    the launch's working dir as ``.`` and its config dir as ``conf``.

    Examples:
        >>> print(_relocate_multirun("dir: /m/runs/s\\ncwd: /m/repo\\n- path: /m/repo/conf", Path("/m/runs/s")))
        dir: runs/s
        cwd: .
        - path: conf
        >>> moved = "hydra:\\n  sweep:\\n    dir: /m/runs/old\\n  overrides:\\n  - hydra.sweep.dir=/m/runs/old\\n"
        >>> print(_relocate_multirun(moved, Path("/m/runs/s")), end="")
        hydra:
          sweep:
            dir: runs/s
          overrides:
          - hydra.sweep.dir=runs/s
    """
    source = record_path(sweep)
    name = source if not Path(source).is_absolute() else f"runs/{sweep.name}"
    launched = _recorded_sweep_dir(text)
    for path in dict.fromkeys([str(Path(sweep).resolve()), launched]):
        if path and Path(path).is_absolute():
            text = text.replace(path, name)
    text = re.sub(r"(cwd: )/\S+", r"\1.", text)
    return re.sub(r"(- path: )/\S+/conf\b", r"\1conf", text)


def _recorded_sweep_dir(text: str) -> str | None:
    """The ``hydra.sweep.dir`` a ``multirun.yaml`` recorded at launch (``None`` if it has none)."""
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError:
        return None
    sweep = ((doc or {}).get("hydra") or {}).get("sweep") if isinstance(doc, dict) else None
    value = sweep.get("dir") if isinstance(sweep, dict) else None
    return str(value) if value else None


def _relocate_summary(path: Path, dest: Path) -> None:
    """A copied ``summary.json`` names the record's own folder as its ``run_dir`` (and its final checkpoint
    by its name under it): the record, not the machine's run dir the run was trained in."""
    if not path.is_file():
        return
    summary = json.loads(path.read_text())
    summary["run_dir"] = record_path(dest)
    if summary.get("checkpoint"):
        summary["checkpoint"] = f"{record_path(dest)}/checkpoints/{Path(summary['checkpoint']).name}"
    path.write_text(json.dumps(summary, indent=1) + "\n")


def _provenance(sweep: Path, dest_root: Path, copied: list[Path]) -> dict:
    """Where the records came from and the commit of the code that ran them: the ``code_commit`` their
    summaries recorded (one commit, or each run's where they differ), else the commit of the checkout
    the sweep dir lies in (``None`` outside one)."""
    from torchrl_atq.recipes.run.provenance import git_commit
    from torchrl_atq.recipes.run.relaunch import read_summary

    commits = {str(dest.relative_to(dest_root)): (read_summary(dest) or {}).get("code_commit") for dest in copied}
    # a sweep dir inside the checkout by its path there; one elsewhere by its name (no machine's path)
    source = record_path(sweep)
    out = {"source": source if not Path(source).is_absolute() else f"runs/{sweep.name}"}
    recorded = set(commits.values())
    if None in recorded:
        out["commit"] = git_commit(sweep)
        out["commit_from"] = "the checkout holding the sweep dir (the runs recorded no code_commit)"
    elif len(recorded) == 1:
        out["commit"], out["commit_from"] = recorded.pop(), "the runs' summary.json (code_commit)"
    else:
        out["commit"], out["commit_from"] = sorted(recorded), "the runs' summary.json (code_commit), per run"
        out["run_commits"] = commits
    return out


# ---------------------------------------------------------------------------------------- resume
def _sweep_jobs(sweep: Path) -> tuple[list[str], list[dict[str, str]], str]:
    """What a sweep was to run, from its ``multirun.yaml``: the fixed command-line overrides, one dict
    of swept values per job (the cartesian product of ``hydra.sweeper.params`` and of the command-line
    comma lists, the command line winning), and the unresolved ``hydra.sweep.subdir``. Nothing without
    that file."""
    from omegaconf import OmegaConf

    path = sweep / "multirun.yaml"
    if not path.is_file():
        return [], [], ""
    hydra = OmegaConf.to_container(OmegaConf.load(path), resolve=False).get("hydra", {})
    task = [str(o) for o in hydra.get("overrides", {}).get("task", [])]
    params = {k: str(v) for k, v in (hydra.get("sweeper", {}).get("params") or {}).items()}
    fixed = []
    for ov in task:
        key, _, value = ov.partition("=")
        if "," in value:
            params[key] = value
        else:
            params.pop(key, None)  # a single value on the command line replaces the preset's sweep
            fixed.append(ov)
    sweeps = {}
    for key, value in params.items():
        if any(t in value for t in ("range(", "choice(", "interval(", "glob(", "[", "{")):
            raise StudyError(f"{path}: the sweep {key}={value} is not a plain comma list; resume its jobs by hand.")
        sweeps[key] = [v.strip() for v in value.split(",")]
    keys = list(sweeps)
    jobs = [dict(zip(keys, combo, strict=True)) for combo in itertools.product(*(sweeps[k] for k in keys))]
    return fixed, jobs, str(hydra.get("sweep", {}).get("subdir", ""))


def _sweep_script(sweep: Path) -> str:
    """The recipe a sweep ran (its ``multirun.yaml``'s ``hydra.job.name``): the offline one for
    ``atq_sac_offline``, else the online one."""
    from omegaconf import OmegaConf

    path = sweep / "multirun.yaml"
    if path.is_file():
        name = OmegaConf.to_container(OmegaConf.load(path), resolve=False).get("hydra", {}).get("job", {}).get("name")
        if name == Path(OFFLINE_SCRIPT).stem:
            return OFFLINE_SCRIPT
    return ONLINE_SCRIPT


def _override_key(overrides) -> str:
    """The overrides as a comparable key: their values as Hydra parses them, so a job's
    ``progress_bar=false`` (the command line) and its run's ``progress_bar=False`` (how the sweeper
    wrote it) are one job."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    parser = OverridesParser.create()

    def value(override: str):
        try:
            return repr(parser.parse_override(override).value())
        except HydraException:
            return override.partition("=")[2]

    return json.dumps({o.partition("=")[0]: value(o) for o in overrides}, sort_keys=True)


def resume_commands(sweep: Path, python: str = "python", apart: list | None = None) -> list[str]:
    """Shell commands that finish a sweep: one per unfinished run and per job never started.

    Each is the job's own launch command with ``hydra.run.dir=<its run dir>``: a launch in a run dir
    that holds an unfinished run continues it from its latest checkpoint
    (:func:`~torchrl_atq.recipes.run.relaunch.plan_launch`), so launching again is the resume. A run
    killed before its first checkpoint gets ``restart=true`` (its records are moved aside, under
    ``.restarted/``, and it starts over). Finished runs get no command.

    A run stopped by a fault (its ``summary.json`` names one: ``no_space``, a full disk, exit status 74;
    ``diverged``, a non-finite update, 65) gets no command in the list: run again as it is, it would meet
    the same full disk or diverge again. Its ``(run dir, fault, exit status, command)`` is appended to
    ``apart`` (when given) for the caller to list apart."""
    from omegaconf import OmegaConf

    sweep = Path(sweep)
    if not sweep.is_dir():
        raise StudyError(f"{str(sweep)!r} is not a directory (give the sweep directory of the study).")
    commands, seen = [], set()
    for cfg_path in sorted(sweep.rglob("config.yaml")):
        run = cfg_path.parent
        if any(part in run.parts for part in SKIPPED_RUN_PARTS):
            continue
        overrides_file = run / ".hydra" / "overrides.yaml"
        overrides = [str(o) for o in OmegaConf.load(overrides_file)] if overrides_file.is_file() else []
        overrides = [o for o in overrides if o.partition("=")[0] not in ("resume", "restart")]
        rec = read_run(run)
        unit, total, script = run_length(rec)
        seen.add(_override_key(overrides))
        step = _checkpoint_step(run, unit)
        if step is None and _finished_record(rec, total, unit) is not None:
            continue  # a committed record of a finished run (no checkpoints)
        if step is not None and _checkpoint_final(run, total):
            continue  # finished; a checkpoint at the end whose run still owes work is continued
        if not overrides_file.is_file():
            raise StudyError(
                f"run {str(run)!r} is unfinished but has no .hydra/overrides.yaml to rebuild its "
                "command from; continue it by hand with resume=<run dir> and its settings."
            )
        extra = [f"hydra.run.dir={run}"] if step is not None else ["restart=true", f"hydra.run.dir={run}"]
        command = " ".join([python, script, *map(shlex.quote, overrides + extra)])
        fault = (read_summary(run) or {}).get("fault")
        if fault:
            if apart is not None:
                apart.append((run, fault, (read_summary(run) or {}).get("exit_status"), command))
            continue
        commands.append(command)
    fixed, jobs, subdir = _sweep_jobs(sweep)
    script = _sweep_script(sweep)
    for job in jobs:
        overrides = fixed + [f"{k}={v}" for k, v in job.items()]
        if _override_key(overrides) in seen:
            continue
        values = {**dict(o.partition("=")[::2] for o in fixed), **job}  # a fixed group choice names the dir too
        run_dir = sweep / _format_subdir(subdir, values)  # the dir Hydra's sweep would have given the job
        commands.append(" ".join([python, script, *map(shlex.quote, overrides + [f"hydra.run.dir={run_dir}"])]))
    return commands


def _format_subdir(subdir: str, job: dict) -> str:
    """The sweep subdir of a job that never ran, from its swept values (``${estimator.kind}`` is the
    estimator group's choice, ``${algo.name}`` the algo group's, ``${run_label}`` the algo's unless it is
    ``sac`` (then the estimator's), ``${hydra:runtime.choices.<group>}``
    that group's, swept as ``<group>`` or ``+<group>``; a key it does not sweep, e.g.
    ``${hydra.job.num}``, becomes ``new``).

    Examples:
        >>> job = {"env": "hopper", "arm": "td3", "seed": "1"}
        >>> _format_subdir("${env}_${hydra:runtime.choices.arm}_seed${seed}", job)
        'hopper_td3_seed1'
        >>> _format_subdir("${run_label}_seed${seed}", {"algo": "sac", "estimator": "qmc", "seed": "0"})
        'qmc_seed0'
    """

    def value(match):
        key = match.group(1)
        if key == "run_label":  # the online recipe's: the algorithm's name, or the SAC family's estimator
            algo = job.get("algo", job.get("+algo"))
            key = "estimator" if algo in (None, "sac") else "algo"
        if key in ("estimator.kind", "algo.name"):  # a config group's choice: swept as the group
            key = key.partition(".")[0]
        if key.startswith("hydra:runtime.choices."):
            key = key[len("hydra:runtime.choices.") :]
        for swept in (key, f"+{key}"):
            if swept in job:
                return job[swept]
        return "new"

    return re.sub(r"\$\{([^}]+)\}", value, subdir)
