"""Plots and a summary table from recipe run directories (CSV logs).

    python sota_scripts/plot.py RUN_OR_SWEEP_DIR [...] --out figures/ [--solved 1000]

Every directory given is searched (recursively) for runs: folders holding ``config.yaml`` and
``logs/scalars/*.csv`` as written by ``atq_sac_online.py`` and ``atq_sac_offline.py``.

Grouping: runs are grouped by every setting of their ``config.yaml`` that differs between the
runs given (the estimator, a dataset, its fraction, a network size...), except the seed and the
keys that do not change what is trained (those a resumed run may change: ``eval.*``, ``logger.*``,
``checkpoint.*``, ``device``, run lengths...). The seeds of a group are aggregated; two runs of a
group with the same seed are refused (one seed would count twice). ``--label-key K`` (repeatable)
groups by ``estimator.kind`` and K only, and warns when the runs of a group differ in more.

The x axis is the run's own unit: collected frames for online runs, gradient updates for offline
runs (one panel per env and unit). ``--max-steps N`` (alias ``--max-frames``) drops what was
logged after step N, to compare runs of different lengths. Writes:

* ``returns.png``: ``--metric`` (default ``eval/return``) vs steps, mean over seeds with a
  min-max band (the paper's Fig. 2 style); a group whose runs logged one point is drawn as markers;
* ``points.png``: points evaluated per actor update (Fig. 4d / Fig. 6 style);
* ``summary.md`` / ``summary.csv``: per group, the final and best value (mean, min, max over
  seeds), mean points per update, with ``--solved`` the step and wall time at which each seed first
  reached that value, the unit and the settings that set the group apart. The table is also printed.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from torchrl_atq.analysis.curves import plot_runs
from torchrl_atq.analysis.runs import AnalysisError


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "runs", nargs="+", help="run directories, or directories containing runs (searched recursively)"
    )
    parser.add_argument("--out", required=True, help="output directory for the PNGs and the summary")
    parser.add_argument(
        "--metric",
        default="eval/return",
        help="return metric to plot (default eval/return; e.g. train/episode_reward, eval/normalized_score)",
    )
    parser.add_argument("--solved", type=float, default=None, help="report steps/time to first reach this value")
    parser.add_argument(
        "--label-key",
        action="append",
        default=None,
        help="group by estimator.kind and this config key only (repeatable, e.g. dataset.fraction); "
        "default: by every setting that differs between the runs",
    )
    parser.add_argument("--title", default="", help="suffix of the panel titles")
    parser.add_argument(
        "--max-steps",
        "--max-frames",
        dest="max_steps",
        type=int,
        default=None,
        help="ignore what was logged after this step (frames online, updates offline)",
    )
    args = parser.parse_args(argv)
    if args.solved is not None and not math.isfinite(args.solved):
        parser.error(f"--solved must be a finite number, got {args.solved}.")
    try:
        table = plot_runs(
            args.runs,
            Path(args.out),
            metric=args.metric,
            solved=args.solved,
            label_keys=args.label_key,
            title=args.title,
            max_steps=args.max_steps,
        )
    except AnalysisError as err:
        raise SystemExit(f"plot.py: {err}") from None  # printed, exit status 1
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
