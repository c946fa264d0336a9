"""Learning curves and a summary table from recipe run directories (what ``plot.py`` draws).

:func:`plot_runs` reads the runs under some paths (:func:`~torchrl_atq.analysis.runs.find_runs`,
:func:`~torchrl_atq.analysis.runs.read_run`), groups their seeds by the settings that differ
(:func:`group_runs`), draws the metric and the points per update (:func:`plot_metric`: mean over
seeds with a min-max band) and writes the summary (:func:`summarize`, :func:`write_summary`). The
command line and the rules are in ``sota_scripts/plot.py``'s docstring.

Examples:
    >>> grid, mean, lo, hi = band([[(0, 1.0), (10, 3.0)], [(0, 3.0), (10, 5.0), (20, 7.0)]])
    >>> grid.tolist(), mean.tolist(), lo.tolist()
    ([0.0, 10.0, 20.0], [2.0, 4.0, 7.0], [1.0, 3.0, 7.0])
"""

from __future__ import annotations

import csv
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from torchrl_atq.analysis.runs import PLOT_FREE_KEYS, AnalysisError, find_runs, read_run, settings_of
from torchrl_atq.recipes.run.logging import scalar_file_name

__all__ = ["band", "group_runs", "load_runs", "plot_metric", "plot_runs", "summarize", "write_summary"]

METHOD_KEY = "estimator.kind"
PROG = "plot.py"


def _is_setting(key: str) -> bool:
    return bool(settings_of({key: None}, PLOT_FREE_KEYS))


def load_runs(paths) -> list[dict]:
    """:func:`~torchrl_atq.analysis.runs.read_run` of every run under ``paths`` that logged CSV scalars."""
    return [read_run(r) for r in find_runs(paths, require=("logs/scalars",), prog=PROG)]


def group_runs(runs: list[dict], label_keys: list[str] | None = None) -> dict:
    """``{(env, unit, method, settings): [runs]}``; ``settings`` is a tuple of ``(key, value)``.

    Without ``label_keys``: every setting whose value differs between ``runs``; with them, those
    keys only (a warning lists what else differs inside a group). Refuses duplicate seeds.
    """
    if label_keys:
        keys = [k for k in label_keys if k != METHOD_KEY]
    else:
        names = sorted({k for r in runs for k in r["config"] if _is_setting(k)})
        keys = [k for k in names if len({repr(r["config"].get(k)) for r in runs}) > 1]
    keys = [k for k in keys if k not in (METHOD_KEY, "env.name")]
    groups = defaultdict(list)
    for r in runs:
        settings = tuple((k, r["config"].get(k)) for k in keys)
        groups[(r["env"], r["unit"], r["method"], settings)].append(r)
    for key, members in groups.items():
        label = describe(key)
        by_seed = defaultdict(list)
        for r in members:
            by_seed[r["seed"]].append(r)
        for seed, same in by_seed.items():
            if len(same) > 1:
                raise AnalysisError(
                    f"{len(same)} runs of the group {label} have seed {seed}: "
                    f"{', '.join(str(r['dir']) for r in same)}. A group averages seeds, so one seed would count "
                    f"twice. Pass one of them, or split the group with --label-key KEY; they differ in: "
                    f"{', '.join(_differing(same, settings_only=False)) or 'nothing (the same run twice?)'}."
                )
        if label_keys:
            extra = _differing(members, settings_only=True)
            if extra:
                print(
                    f"plot.py: warning: the runs of {label} also differ in {', '.join(extra)} "
                    "(grouped by --label-key only).",
                    file=sys.stderr,
                )
    return dict(groups)


def _differing(runs: list[dict], settings_only: bool) -> list[str]:
    names = sorted({k for r in runs for k in r["config"]})
    return [
        k
        for k in names
        if k != "seed"
        and (not settings_only or _is_setting(k))
        and k not in (METHOD_KEY, "env.name")
        and len({repr(r["config"].get(k)) for r in runs}) > 1
    ]


def settings_label(settings) -> str:
    return ", ".join(f"{k}={v}" for k, v in settings)


def describe(key) -> str:
    env, unit, method, settings = key
    extra = settings_label(settings)
    return f"({env}, {method}{', ' + extra if extra else ''})"


def band(series: list[list[tuple[int, float]]]):
    """Common steps grid (the union), and mean / min / max over runs (each interpolated; no
    extrapolation past a run's last step)."""
    grid = np.array(sorted({s for run in series for s, _ in run}), dtype=float)
    stack = []
    for run in series:
        x = np.array([s for s, _ in run], dtype=float)
        y = np.array([v for _, v in run], dtype=float)
        yi = np.interp(grid, x, y)
        yi[(grid < x[0]) | (grid > x[-1])] = np.nan
        stack.append(yi)
    stack = np.array(stack)
    import warnings

    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return grid, np.nanmean(stack, 0), np.nanmin(stack, 0), np.nanmax(stack, 0)


def plot_metric(groups, metric: str, out: Path, ylabel: str, title: str) -> list[dict]:
    """One panel per (env, unit); returns what each panel shows (title, x label, and per curve its
    label and marker), empty when nothing was drawn (then no file is written)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    key = scalar_file_name(metric)
    panels = sorted({(env, unit) for env, unit, _, _ in groups})
    if not panels:  # e.g. only SAC runs: no points-per-update figure
        return []
    fig, axes = plt.subplots(1, len(panels), figsize=(5.2 * len(panels), 3.8), squeeze=False)
    drew = False
    shown = []
    for ax, (env, unit) in zip(axes[0], panels, strict=False):
        for (e, u, method, settings), runs in sorted(groups.items(), key=lambda kv: repr(kv[0])):
            series = [r["scalars"][key] for r in runs if r["scalars"].get(key)]
            if (e, u) != (env, unit) or not series:
                continue
            x, mean, lo, hi = band(series)
            marker = "o" if min(len(s) for s in series) == 1 else None  # one point: no line to draw
            extra = settings_label(settings)
            (line,) = ax.plot(
                x, mean, marker=marker, label=f"{method}{' ' + extra if extra else ''} ({len(series)} seeds)"
            )
            ax.fill_between(x, lo, hi, alpha=0.2, color=line.get_color())
            drew = True
        ax.set_title(f"{env}: {title}")
        ax.set_xlabel(unit)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize=8)
        shown.append(
            {
                "title": ax.get_title(),
                "xlabel": ax.get_xlabel(),
                "curves": [(ln.get_label(), ln.get_marker()) for ln in ax.lines],
            }
        )
    fig.tight_layout()
    if drew:
        fig.savefig(out, dpi=110)
    plt.close(fig)
    return shown if drew else []


def first_reach(series, threshold):
    for step, value in series:
        if value >= threshold:
            return step
    return None


def value_at(series, step):
    for s, v in series:
        if s >= step:
            return v
    return None


def summarize(groups, metric: str, solved: float | None) -> list[dict]:
    key = scalar_file_name(metric)
    rows = []
    for (env, unit, method, settings), runs in sorted(groups.items(), key=lambda kv: repr(kv[0])):
        finals, bests, points, drawn, reach, reach_s = [], [], [], [], [], []
        for r in runs:
            s = r["scalars"]
            series = s.get(key, [])
            if series:
                finals.append(series[-1][1])
                bests.append(max(v for _, v in series))
            if s.get("train_num_points"):
                # per-update mean: weight each logged interval by its number of updates
                upd = dict(s.get("train_updates", []))
                prev, num, den = 0.0, 0.0, 0.0
                for step, v in s["train_num_points"]:
                    n = upd.get(step, prev) - prev
                    prev = upd.get(step, prev)
                    num, den = num + v * max(n, 0), den + max(n, 0)
                points.append(num / den if den else float("nan"))
            if s.get("train_points_drawn"):
                drawn.append(float(np.mean([v for _, v in s["train_points_drawn"]])))
            if solved is not None and series:
                f = first_reach(series, solved)
                reach.append(f)
                reach_s.append(value_at(s.get("time_elapsed_s", []), f) if f is not None else None)
        rows.append(
            {
                "env": env,
                "method": method,
                "unit": unit,
                "settings": settings_label(settings),
                "seeds": len(runs),
                "final": finals,
                "best": bests,
                "points_per_update": float(np.mean(points)) if points else None,
                "points_drawn": float(np.mean(drawn)) if drawn else None,
                "solved_steps": reach,
                "solved_seconds": reach_s,
            }
        )
    return rows


def _fmt(values):
    if not values:
        return "-"
    a = np.array(values, dtype=float)
    return f"{a.mean():.1f} [{a.min():.1f}, {a.max():.1f}]"


def _fmt_reach(values):
    if not values:
        return "-"
    return ", ".join("not reached" if v is None else f"{v:.0f}" for v in values)


def write_summary(rows, out: Path, metric: str, solved) -> str:
    head = [
        "env",
        "method",
        "seeds",
        f"final {metric} mean [min, max]",
        f"best {metric} mean [min, max]",
        "points / update (evaluated)",
        "points / update (drawn)",
    ]
    if solved is not None:
        head += [f"steps to {metric} >= {solved:g} (per seed)", "wall s to reach (per seed)"]
    head += ["unit", "settings"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    with open(out / "summary.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        for r in rows:
            cells = [
                r["env"],
                r["method"],
                str(r["seeds"]),
                _fmt(r["final"]),
                _fmt(r["best"]),
                "-" if r["points_per_update"] is None else f"{r['points_per_update']:.2f}",
                "-" if r["points_drawn"] is None else f"{r['points_drawn']:.2f}",
            ]
            if solved is not None:
                cells += [_fmt_reach(r["solved_steps"]), _fmt_reach(r["solved_seconds"])]
            cells += [r["unit"], r["settings"] or "-"]
            w.writerow(cells)
            lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(text)
    return text


def plot_runs(
    paths,
    out: Path,
    *,
    metric: str = "eval/return",
    solved: float | None = None,
    label_keys: list[str] | None = None,
    title: str = "",
    max_steps: int | None = None,
) -> str:
    """Read, group, plot and summarize the runs under ``paths`` into ``out`` (``returns.png``,
    ``points.png``, ``summary.md``, ``summary.csv``); returns the summary table (markdown)."""
    runs = load_runs(paths)
    if max_steps is not None:
        for r in runs:
            r["scalars"] = {k: [(f, v) for f, v in rows if f <= max_steps] for k, rows in r["scalars"].items()}
    if label_keys:
        known = {k for r in runs for k in r["config"]}
        unknown = [k for k in label_keys if k not in known]
        if unknown:
            raise AnalysisError(
                f"--label-key {', '.join(unknown)} is in no run's config.yaml; keys: "
                f"{', '.join(sorted(k for k in known if _is_setting(k)))}.",
                prog=PROG,
            )
    groups = group_runs(runs, label_keys)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    metric_key = scalar_file_name(metric)
    if not any(r["scalars"].get(metric_key) for r in runs):
        have = sorted({k for r in runs for k in r["scalars"]})
        raise AnalysisError(f"no run logged {metric!r} ({metric_key}.csv); logged metrics: {have}.", prog=PROG)
    plot_metric(groups, metric, out / "returns.png", metric, f"{metric} {title}".strip())
    has_points = plot_metric(
        {k: v for k, v in groups.items() if k[2] != "sac"},
        "train/num_points",
        out / "points.png",
        "points evaluated per update",
        f"points per update {title}".strip(),
    )
    rows = summarize(groups, metric, solved)
    print(f"{len(runs)} runs in {len(groups)} groups -> {out}/returns.png" + (", points.png" if has_points else ""))
    return write_summary(rows, out, metric, solved)
