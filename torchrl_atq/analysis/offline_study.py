"""The offline data-fraction study (the paper's Table 1 at CPU scale), read from its run directories.

What ``python sota_scripts/study.py offline`` does: :func:`aggregate_offline` reads finished runs of
``atq_sac_offline.py`` (:func:`load_offline_run`), checks that they form one study
(:func:`check_offline_runs`: one dataset, one setting of everything an arm does not choose), computes per
data fraction the rliable statistics (:func:`offline_aggregates`: IQM of the final and of the mean
normalized score over training with 95% bootstrap CIs per algorithm, the probability that ATQ improves on
every other algorithm, the mean normalized-score curves) and writes ``offline_study.csv`` (one row per
run), and ``offline_study_<dataset>/`` with ``summary.md`` (a table laid out like the paper's Table 1),
``aggregates.json`` and the figures. The bootstrap helpers are the online study's
(:mod:`torchrl_atq.analysis.study`).

An arm is ``(fraction, algo)``, ``algo`` being the summary's label: ``atq`` (or another estimator kind
on the SAC-N backbone), ``sac_n``, ``cql``, ``iql``, ``bc``, ``edac``, ``td3_bc``, ``awac``, ``dt``. The arms
may differ only in what the algorithm itself is (``algo.*``, ``estimator.*``) and its published learning
rates (``optim.*_lr``); networks, batch, number of updates, dataset and evaluation schedule must be the same for all.

Examples:
    >>> [_algo_order(a) for a in ("bc", "atq", "sac_n", "dt", "qmc")]
    [4, 0, 1, 8, 9]
"""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from torchrl_atq.analysis.runs import BOOKKEEPING_KEYS, read_run, record_path, settings_of
from torchrl_atq.analysis.study import (
    OFFLINE_SCRIPT,
    RECORD_DEFAULTS,
    StudyError,
    _finished_record,
    _slug,
    eval_curve,
    find_runs,
    improvement_intervals,
    iqm_intervals,
    mean_curve_intervals,
    power_table,
    run_length,
)

__all__ = [
    "OFFLINE_COLUMNS",
    "OFFLINE_STUDY_FREE_KEYS",
    "aggregate_offline",
    "check_offline_runs",
    "load_offline_run",
    "offline_aggregates",
    "offline_summary_markdown",
    "write_offline_csv",
]

#: the columns of offline_study.csv, in order (the first eight are the study's; the rest say more)
OFFLINE_COLUMNS = (
    "dataset",
    "fraction",
    "algo",
    "seed",
    "updates",
    "final_normalized_score",
    "mean_points_per_update",
    "wall_s",
    "final_return",
    "auc_normalized_score",
    "best_normalized_score",
    "num_evals",
    "final_episodes",
    "transitions",
    "num_qvalue_nets",
    "max_level",
    "beta",
    "run_dir",
)
#: config keys in which the arms of one study may differ: which algorithm (``algo``, ``estimator``), its
#: published learning rates, the data fraction (the table's rows; the episodes kept follow the seed)
#: and the bookkeeping
OFFLINE_STUDY_FREE_KEYS = (
    "algo",
    "estimator",
    "optim.actor_lr",
    "optim.critic_lr",
    "optim.alpha_lr",
    "dataset.fraction",
    *BOOKKEEPING_KEYS,
)
#: the order of the paper's Table 1 columns; other labels (e.g. ``qmc``) after them
#: the order of the tables' columns: Table 1's (ATQ, SAC-N, CQL, IQL, BC), then the paper's other offline baselines
_ALGOS = ("atq", "sac_n", "cql", "iql", "bc", "edac", "td3_bc", "awac", "dt")
_COLUMNS = ("final_normalized_score", "auc_normalized_score")


def _algo_order(algo: str) -> int:
    return _ALGOS.index(algo) if algo in _ALGOS else len(_ALGOS)


def load_offline_run(run: Path) -> dict:
    """One finished offline run: identity, settings, evaluation history and counters, from its record
    (``summary.json``, ``evaluations.jsonl``; a committed copy of those files reads the same). Refuses a
    run of another recipe, an unfinished run and one with fewer than two evaluations."""
    run = Path(run)
    if not (run / "config.yaml").is_file():
        raise StudyError(f"{str(run)!r} has no config.yaml: not a run directory of {OFFLINE_SCRIPT}.")
    rec = read_run(run)
    if rec["unit"] != "updates" or "dataset" not in rec["cfg"]:
        raise StudyError(
            f"{str(run / 'config.yaml')!r} is not an offline-recipe config (no dataset section, or a "
            f"collector): `study.py offline` reads runs of {OFFLINE_SCRIPT}; online runs go to `study.py aggregate`."
        )
    unit, total, _ = run_length(rec)
    record = _finished_record(rec, total, unit)
    if record is None:
        raise StudyError(
            f"run {str(run)!r} is unfinished (no finished summary.json at optim.num_updates={total}): "
            "continue it first (python sota_scripts/study.py resume <sweep dir> prints the command), "
            "or leave it out."
        )
    counters, evals = record
    evals = [e for e in evals if e.get("normalized_score") is not None]
    updates, scores, auc = eval_curve(
        run,
        evals,
        "updates",
        "normalized_score",
        too_few=" with a normalized score; the curves and the mean over training need at least 2 "
        "(eval.interval_updates > 0).",
        values_name="normalized scores",
    )
    summary, cfg = rec["summary"], rec["cfg"]
    flat = {**RECORD_DEFAULTS, **rec["config"]}  # a key the record predates: the value it ran with
    points = summary.get("mean_points_per_update")
    return {
        "dir": run,
        "dataset": str(summary.get("dataset_name") or cfg["dataset"]["name"]),
        "fraction": float(summary["fraction"]),
        "algo": str(summary["algo"]),
        "seed": int(cfg["seed"]),
        "updates": counters["updates"],
        "final_normalized_score": float(summary["final_normalized_score"]),
        "mean_points_per_update": None if points is None else float(points),
        "wall_s": counters["elapsed_s"],
        "final_return": float(summary["final_return"]),
        "auc_normalized_score": auc,
        "best_normalized_score": float(scores.max()),
        "num_evals": len(evals),
        "final_episodes": summary.get("final_episodes"),
        "transitions": summary.get("transitions"),
        "num_qvalue_nets": summary.get("num_qvalue_nets"),
        "max_level": summary.get("max_level"),
        "beta": flat.get("env.beta") if isinstance(flat.get("env.beta"), (int, float)) else flat.get("dataset.beta"),
        "eval_updates": updates,
        "eval_scores": scores,
        "base_levels": [(s, v) for s, v in rec["scalars"].get("train_base_level", []) if s <= counters["updates"]],
        "points": [(s, v) for s, v in rec["scalars"].get("train_num_points", []) if s <= counters["updates"]],
        "settings": settings_of(flat, OFFLINE_STUDY_FREE_KEYS),
        "algo_settings": {k: v for k, v in flat.items() if k.startswith(("algo.", "estimator.", "optim."))},
    }


def check_offline_runs(runs: list[dict]) -> dict[float, dict[str, list[dict]]]:
    """``{fraction: {algo: runs sorted by seed}}``, fractions ascending and algorithms in Table 1's
    order; refuses several datasets, two runs of one arm with one seed, arms that differ in more than
    the algorithm (:data:`OFFLINE_STUDY_FREE_KEYS`), an algorithm whose runs differ in its own settings,
    runs of one arm evaluated at different updates, and fewer than two algorithms."""
    datasets = sorted({r["dataset"] for r in runs})
    if len(datasets) > 1:
        raise StudyError(
            f"runs of {len(datasets)} datasets ({', '.join(datasets)}): one dataset per call (the "
            "statistics are per dataset)."
        )
    ref = runs[0]
    for r in runs[1:]:
        if r["settings"] != ref["settings"]:
            keys = sorted(
                k for k in set(r["settings"]) | set(ref["settings"]) if r["settings"].get(k) != ref["settings"].get(k)
            )
            shown = ", ".join(f"{k}: {ref['settings'].get(k)!r} vs {r['settings'].get(k)!r}" for k in keys[:6])
            raise StudyError(
                f"runs {str(ref['dir'])!r} and {str(r['dir'])!r} differ in more than the algorithm ({shown}): "
                "every arm of the study must share networks, batch, updates, data and evaluation schedule."
            )
    groups: dict[float, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for r in runs:
        arm = groups[r["fraction"]][r["algo"]]
        if any(o["seed"] == r["seed"] for o in arm):
            other = next(o for o in arm if o["seed"] == r["seed"])
            raise StudyError(
                f"two runs of {r['algo']} at fraction {r['fraction']:g} with seed {r['seed']}: "
                f"{str(other['dir'])!r} and {str(r['dir'])!r}; keep one."
            )
        arm.append(r)
    algos = {r["algo"] for r in runs}
    if len(algos) < 2:
        raise StudyError(
            f"only one algorithm ({', '.join(algos)}) in {len(runs)} runs: a comparison needs at least two "
            "(the study's: atq, sac_n, cql, iql, bc, edac, td3_bc, awac, dt)."
        )
    for algo in algos:
        mine = [r for r in runs if r["algo"] == algo]
        for r in mine[1:]:
            if r["algo_settings"] != mine[0]["algo_settings"]:
                raise StudyError(
                    f"the {algo} runs {str(mine[0]['dir'])!r} and {str(r['dir'])!r} differ in their algorithm "
                    "settings (algo.*, estimator.*, optim.*): one setting per algorithm."
                )
    out = {}
    for fraction in sorted(groups):
        arms = {}
        for algo in sorted(groups[fraction], key=lambda a: (_algo_order(a), a)):
            arm = sorted(groups[fraction][algo], key=lambda r: r["seed"])
            for r in arm[1:]:
                if not np.array_equal(r["eval_updates"], arm[0]["eval_updates"]):
                    raise StudyError(
                        f"the {algo} runs at fraction {fraction:g} were evaluated at different updates "
                        f"({str(arm[0]['dir'])!r} vs {str(r['dir'])!r}): the curves need one schedule."
                    )
            arms[algo] = arm
        out[fraction] = arms
    return out


def offline_aggregates(groups: dict[float, dict[str, list[dict]]], reps: int, seed: int) -> dict:
    """Per fraction: the IQM (final and mean-over-training normalized score) with 95% CIs per algorithm,
    the probability of improvement of ATQ (else of the first algorithm) over every other one, the seeds a
    t-test would need, and the mean normalized-score curves with CIs."""
    out = {"reps": reps, "confidence": 0.95, "fractions": {}}
    for fraction, arms in groups.items():
        entry = {"arms": {}, "improvement": {}}
        for column in _COLUMNS:
            scores = {a: [r[column] for r in runs] for a, runs in arms.items()}
            for a, v in iqm_intervals(scores, reps, seed).items():
                entry["arms"].setdefault(a, {})[column] = v
        names = list(arms)
        base = "atq" if "atq" in arms else names[0]
        if len(names) > 1:
            for column in _COLUMNS:
                pairs = {
                    f"{base}>{o}": ([r[column] for r in arms[base]], [r[column] for r in arms[o]])
                    for o in names
                    if o != base
                }
                for k, v in improvement_intervals(pairs, reps, seed).items():
                    entry["improvement"].setdefault(k, {})[column] = v
            entry["power"] = power_table(arms, base, columns=_COLUMNS)
        for a, runs in arms.items():
            entry["arms"][a]["seeds"] = [r["seed"] for r in runs]
            entry["arms"][a]["wall_s"] = float(np.mean([r["wall_s"] for r in runs]))
            points = [r["mean_points_per_update"] for r in runs if r["mean_points_per_update"] is not None]
            entry["arms"][a]["mean_points_per_update"] = float(np.mean(points)) if points else None
        curves = mean_curve_intervals(
            {a: np.array([r["eval_scores"] for r in runs]) for a, runs in arms.items()}, reps, seed
        )
        entry["curves"] = {a: {"updates": arms[a][0]["eval_updates"].tolist(), **c} for a, c in curves.items()}
        out["fractions"][f"{fraction:g}"] = entry
    return out


def _cell(v: dict) -> str:
    return f"{v['iqm']:.1f} [{v['lo']:.1f}, {v['hi']:.1f}]"


def offline_summary_markdown(dataset: str, groups: dict, agg: dict) -> str:
    """The study's tables: Table 1's layout (rows: data fractions, columns: algorithms; IQM final
    normalized score [95% CI]), then the mean over training, which differences lie inside the CIs, the
    points per update and wall clock per arm, and the seeds a t-test would need."""
    algos = sorted({a for arms in groups.values() for a in arms}, key=lambda a: (_algo_order(a), a))
    n_runs = sum(len(runs) for arms in groups.values() for runs in arms.values())
    lines = [
        f"# Offline study: {dataset}",
        "",
        f"{n_runs} runs; IQM and probability of improvement with 95% stratified-bootstrap CIs (rliable, "
        f"{agg['reps']} resamples, over runs). Normalized score: 100 x (R - R_min) / (R_max - R_min) with the "
        "dataset's reference returns. Final: the last evaluation; mean over training: the trapezoid of the "
        "evaluation curve over its span of updates.",
        "",
    ]
    fewest = min(len(runs) for arms in groups.values() for runs in arms.values())
    if fewest < 5:
        lines += [
            f"Only {fewest} seed(s) in the smallest arm: a bootstrap over so few runs cannot be wider than "
            "their spread, so those CIs understate the uncertainty.",
            "",
        ]
    for column, title in (("final_normalized_score", "final"), ("auc_normalized_score", "mean over training")):
        head = ["data fraction", *algos]
        has_sac_n = any("atq>sac_n" in agg["fractions"][f"{f:g}"]["improvement"] for f in groups)
        if has_sac_n:
            head.append("P(ATQ > SAC-N)")
        lines += [f"IQM {title} normalized score [95% CI] (seeds):", "", "| " + " | ".join(head) + " |"]
        lines.append("|" + "---|" * len(head))
        for f, arms in groups.items():
            entry = agg["fractions"][f"{f:g}"]
            cells = [f"{100 * f:g}%"]
            for a in algos:
                cells.append(f"{_cell(entry['arms'][a][column])} ({len(arms[a])})" if a in arms else "-")
            if has_sac_n:
                p = entry["improvement"].get("atq>sac_n", {}).get(column)
                cells.append(f"{p['p']:.2f} [{p['lo']:.2f}, {p['hi']:.2f}]" if p else "-")
            lines.append("| " + " | ".join(cells) + " |")
        lines.append("")
    lines += ["Which differences are inside the CIs (final normalized score):", ""]
    for f in groups:
        entry = agg["fractions"][f"{f:g}"]
        for k, v in entry["improvement"].items():
            base, other = k.split(">")
            x, y = entry["arms"][base]["final_normalized_score"], entry["arms"][other]["final_normalized_score"]
            overlap = x["lo"] <= y["hi"] and y["lo"] <= x["hi"]
            p = v["final_normalized_score"]
            verdict = "contains 0.5: no evidence either way" if p["lo"] <= 0.5 <= p["hi"] else "excludes 0.5"
            lines.append(
                f"- {100 * f:g}%: {base} {x['iqm']:.1f} vs {other} {y['iqm']:.1f}: IQM CIs "
                f"{'overlap' if overlap else 'are disjoint'}; P({base} > {other}) {p['p']:.2f} "
                f"[{p['lo']:.2f}, {p['hi']:.2f}], {verdict}."
            )
    lines += [
        "",
        "| data fraction | algo | seeds | best normalized score (mean) | mean points / update | wall s / run (mean) |",
        "|---|---|---|---|---|---|",
    ]
    for f, arms in groups.items():
        entry = agg["fractions"][f"{f:g}"]
        for a, runs in arms.items():
            pts = entry["arms"][a]["mean_points_per_update"]
            lines.append(
                f"| {100 * f:g}% | {a} | {', '.join(str(r['seed']) for r in runs)} | "
                f"{np.mean([r['best_normalized_score'] for r in runs]):.1f} | "
                f"{'n/a' if pts is None else f'{pts:.2f}'} | {entry['arms'][a]['wall_s']:.0f} |"
            )
    lines += [
        "",
        "Seeds per arm that a two-sided t-test (alpha 0.05, power 0.8) would need to detect the measured "
        "difference of mean final scores at the measured spread (a planning number, not evidence):",
        "",
        "| data fraction | comparison | difference of means | pooled sd | seeds per arm |",
        "|---|---|---|---|---|",
    ]
    for f in groups:
        for k, v in agg["fractions"][f"{f:g}"].get("power", {}).items():
            p = v["final_normalized_score"]
            n = "n/a" if p["seeds_per_arm"] is None else str(p["seeds_per_arm"])
            lines.append(f"| {100 * f:g}% | {k.replace('>', ' - ')} | {p['delta']:.1f} | {p['pooled_sd']:.1f} | {n} |")
    lines += [
        "",
        "Figures: curves.png (mean normalized score over updates, 95% CI bands, one panel per fraction), "
        "final.png (IQM final normalized score with its 95% CI per fraction and algorithm).",
        "",
    ]
    return "\n".join(lines)


def plot_offline(dataset: str, groups: dict, agg: dict, out: Path) -> list[Path]:
    """``curves.png`` and ``final.png`` under ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    algos = sorted({a for arms in groups.values() for a in arms}, key=lambda a: (_algo_order(a), a))
    colors = {a: f"C{i}" for i, a in enumerate(algos)}
    written = []
    fig, axes = plt.subplots(1, len(groups), figsize=(5 * len(groups), 3.8), squeeze=False, sharey=True)
    for ax, (f, arms) in zip(axes[0], groups.items(), strict=True):
        for a in arms:
            c = agg["fractions"][f"{f:g}"]["curves"][a]
            ax.plot(c["updates"], c["mean"], color=colors[a], label=f"{a} ({len(arms[a])} seeds)")
            ax.fill_between(c["updates"], c["lo"], c["hi"], color=colors[a], alpha=0.2)
        ax.set_title(f"{dataset}, {100 * f:g}% of the episodes")
        ax.set_xlabel("updates")
        ax.legend(fontsize=8)
    axes[0][0].set_ylabel("normalized score (mean, 95% CI)")
    fig.tight_layout()
    written.append(out / "curves.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(1.6 + 1.2 * len(groups) * len(algos) / 2, 3.8))
    width = 0.8 / len(algos)
    for i, (f, arms) in enumerate(groups.items()):
        for j, a in enumerate(algos):
            if a not in arms:
                continue
            v = agg["fractions"][f"{f:g}"]["arms"][a]["final_normalized_score"]
            x = i + (j - (len(algos) - 1) / 2) * width
            ax.bar(x, v["iqm"], width, color=colors[a], alpha=0.6, label=a if i == 0 else None)
            ax.errorbar(x, v["iqm"], yerr=[[v["iqm"] - v["lo"]], [v["hi"] - v["iqm"]]], color="k", capsize=3)
            ax.scatter([x] * len(v["values"]), v["values"], color="k", s=8, zorder=3)
    ax.set_xticks(range(len(groups)), [f"{100 * f:g}%" for f in groups])
    ax.set_xlabel("data fraction")
    ax.set_ylabel("final normalized score (IQM, 95% CI; dots: runs)")
    ax.set_title(dataset)
    ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(out / "final.png")
    fig.savefig(written[-1], dpi=110)
    plt.close(fig)
    return written


def write_offline_csv(path: Path, runs: list[dict], dataset: str) -> int:
    """Write this dataset's rows into ``path``, keeping the rows of other datasets already there."""
    kept = []
    if path.is_file():
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            if reader.fieldnames is None or not set(OFFLINE_COLUMNS) <= set(reader.fieldnames):
                raise StudyError(
                    f"{str(path)!r} exists but is not an offline study CSV (columns {reader.fieldnames}); "
                    "move it away or pass another --out."
                )
            kept = [row for row in reader if row["dataset"] != dataset]
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=OFFLINE_COLUMNS)
        w.writeheader()
        w.writerows(kept)
        for r in sorted(runs, key=lambda r: (r["fraction"], _algo_order(r["algo"]), r["algo"], r["seed"])):
            w.writerow({c: (record_path(r["dir"]) if c == "run_dir" else r[c]) for c in OFFLINE_COLUMNS})
    return len(kept) + len(runs)


def aggregate_offline(paths, out: Path, reps: int = 2000, seed: int = 0) -> dict:
    """Read, check, aggregate and write (see the module docstring); returns the aggregates."""
    if reps < 100:
        raise StudyError(f"--reps must be >= 100 bootstrap resamples, got {reps}.")
    runs = [load_offline_run(r) for r in find_runs(paths)]
    groups = check_offline_runs(runs)
    dataset = runs[0]["dataset"]
    agg = offline_aggregates(groups, reps, seed)
    out = Path(out)
    sub = out / f"offline_study_{_slug(dataset)}"
    sub.mkdir(parents=True, exist_ok=True)
    n_rows = write_offline_csv(out / "offline_study.csv", runs, dataset)
    (sub / "aggregates.json").write_text(json.dumps({"dataset": dataset, **agg}, indent=1))
    text = offline_summary_markdown(dataset, groups, agg)
    (sub / "summary.md").write_text(text)
    figures = plot_offline(dataset, groups, agg, sub)
    print(text)
    print(
        f"{len(runs)} runs of {dataset} -> {out / 'offline_study.csv'} ({n_rows} rows), {sub}/: summary.md, "
        f"aggregates.json, {', '.join(p.name for p in figures)}"
    )
    return {"dataset": dataset, **agg, "figures": [str(p) for p in figures]}
