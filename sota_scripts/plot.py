"""Plots and a summary table from recipe run directories (CSV logs).

    python sota_scripts/plot.py RUN_OR_SWEEP_DIR [...] --out figures/ [--solved 1000]

Every directory given is searched (recursively) for runs: folders holding ``config.yaml`` and
``logs/scalars/*.csv`` as written by ``atq_sac_online.py`` (and the offline recipe). Runs are
grouped by (env, estimator[, label]) and seeds are aggregated. Writes:

``--max-frames N`` drops what was logged after N frames (to compare runs of different lengths).

* ``returns.png``: ``--metric`` (default ``eval/return``) vs frames, one panel per env, mean over
  seeds with a min-max band (the paper's Fig. 2 style);
* ``points.png``: points evaluated per actor update vs frames (Fig. 4d / Fig. 6 style);
* ``summary.md`` / ``summary.csv``: per group, the final and best return (mean, min, max over
  seeds), mean points per update, and with ``--solved`` the frames and wall time at which each
  seed first reached that return. The table is also printed.
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from torchrl_atq.recipes.logging import read_scalars, scalar_file_name


def find_runs(paths: list[str]) -> list[Path]:
    runs = []
    for p in paths:
        p = Path(p)
        if not p.exists():
            raise SystemExit(f"plot.py: {str(p)!r} does not exist.")
        candidates = [p] if (p / "config.yaml").is_file() else [c.parent for c in sorted(p.rglob("config.yaml"))]
        for c in candidates:
            if (c / "logs" / "scalars").is_dir() and c not in runs:
                runs.append(c)
    if not runs:
        raise SystemExit(
            f"plot.py: no run directories under {paths} (a run holds config.yaml and logs/scalars/*.csv)."
        )
    return runs


def load_run(run: Path, label_key: str | None) -> dict:
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(run / "config.yaml")
    env = OmegaConf.select(cfg, "env.name") or OmegaConf.select(cfg, "dataset.name") or "?"
    method = OmegaConf.select(cfg, "estimator.kind") or "?"
    if label_key:
        method = f"{method} {label_key}={OmegaConf.select(cfg, label_key)}"
    return {
        "dir": run,
        "env": str(env),
        "method": str(method),
        "seed": OmegaConf.select(cfg, "seed"),
        "scalars": read_scalars(run / "logs"),
    }


def band(series: list[list[tuple[int, float]]]):
    """Common frames grid (the union), and mean / min / max over runs (each interpolated; no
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
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return grid, np.nanmean(stack, 0), np.nanmin(stack, 0), np.nanmax(stack, 0)


def plot_metric(groups, metric: str, out: Path, ylabel: str, title: str) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    key = scalar_file_name(metric)
    envs = sorted({env for env, _ in groups})
    if not envs:  # e.g. only SAC runs: no points-per-update figure
        return False
    fig, axes = plt.subplots(1, len(envs), figsize=(5.2 * len(envs), 3.8), squeeze=False)
    drew = False
    for ax, env in zip(axes[0], envs):
        for (e, method), runs in sorted(groups.items()):
            series = [r["scalars"][key] for r in runs if r["scalars"].get(key)]
            if e != env or not series:
                continue
            x, mean, lo, hi = band(series)
            (line,) = ax.plot(x, mean, label=f"{method} ({len(series)} seeds)")
            ax.fill_between(x, lo, hi, alpha=0.2, color=line.get_color())
            drew = True
        ax.set_title(f"{env}: {title}")
        ax.set_xlabel("frames")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    if drew:
        fig.savefig(out, dpi=110)
    plt.close(fig)
    return drew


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
    for (env, method), runs in sorted(groups.items()):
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
        rows.append({
            "env": env,
            "method": method,
            "seeds": len(runs),
            "final": finals,
            "best": bests,
            "points_per_update": float(np.mean(points)) if points else None,
            "points_drawn": float(np.mean(drawn)) if drawn else None,
            "solved_frames": reach,
            "solved_seconds": reach_s,
        })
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
    head = ["env", "method", "seeds", f"final {metric} mean [min, max]", f"best {metric} mean [min, max]",
            "points / update (evaluated)", "points / update (drawn)"]
    if solved is not None:
        head += [f"frames to {metric} >= {solved:g} (per seed)", "wall s to reach (per seed)"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    with open(out / "summary.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        for r in rows:
            cells = [r["env"], r["method"], str(r["seeds"]), _fmt(r["final"]), _fmt(r["best"]),
                     "-" if r["points_per_update"] is None else f"{r['points_per_update']:.2f}",
                     "-" if r["points_drawn"] is None else f"{r['points_drawn']:.2f}"]
            if solved is not None:
                cells += [_fmt_reach(r["solved_frames"]), _fmt_reach(r["solved_seconds"])]
            w.writerow(cells)
            lines.append("| " + " | ".join(cells) + " |")
    text = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(text)
    return text


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run directories, or directories containing runs (searched recursively)")
    parser.add_argument("--out", required=True, help="output directory for the PNGs and the summary")
    parser.add_argument("--metric", default="eval/return", help="return metric to plot (default eval/return; "
                        "e.g. train/episode_reward)")
    parser.add_argument("--solved", type=float, default=None, help="report frames/time to first reach this return")
    parser.add_argument("--label-key", default=None, help="extra config key to split methods by (e.g. estimator.base_level)")
    parser.add_argument("--title", default="", help="suffix of the panel titles")
    parser.add_argument("--max-frames", type=int, default=None,
                        help="ignore what was logged after this many frames (compare runs of different lengths)")
    args = parser.parse_args(argv)
    if args.solved is not None and not math.isfinite(args.solved):
        parser.error(f"--solved must be a finite number, got {args.solved}.")

    runs = [load_run(r, args.label_key) for r in find_runs(args.runs)]
    if args.max_frames is not None:
        for r in runs:
            r["scalars"] = {k: [(f, v) for f, v in rows if f <= args.max_frames] for k, rows in r["scalars"].items()}
    groups = defaultdict(list)
    for r in runs:
        groups[(r["env"], r["method"])].append(r)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    metric_key = scalar_file_name(args.metric)
    if not any(r["scalars"].get(metric_key) for r in runs):
        have = sorted({k for r in runs for k in r["scalars"]})
        raise SystemExit(f"plot.py: no run logged {args.metric!r} ({metric_key}.csv); logged metrics: {have}.")
    plot_metric(groups, args.metric, out / "returns.png", args.metric, f"{args.metric} {args.title}".strip())
    has_points = plot_metric(
        {k: v for k, v in groups.items() if k[1].split()[0] != "sac"},
        "train/num_points", out / "points.png", "points evaluated per update", f"points per update {args.title}".strip(),
    )
    rows = summarize(groups, args.metric, args.solved)
    print(f"{len(runs)} runs in {len(groups)} groups -> {out}/returns.png" + (", points.png" if has_points else ""))
    print(write_summary(rows, out, args.metric, args.solved))
    return 0


if __name__ == "__main__":
    sys.exit(main())
