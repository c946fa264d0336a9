r"""Aggregate, record and resume the CPU-scale evidence studies: online SAC vs ATQ vs matched plain QMC
(and CrossQ vs ATQ-CrossQ, and the online recipe's TD3, DDPG, PPO and RPO), and the offline data-fraction
study (ATQ, SAC-N, CQL, IQL, BC).

    python sota_scripts/atq_sac_online.py -m experiment=cpu_study_hopper         # the 15 runs
    python sota_scripts/study.py aggregate runs/cpu_study/Hopper-v5/<stamp> --out docs/results
    python sota_scripts/study.py resume runs/cpu_study/Hopper-v5/<stamp>        # commands for what is left
    python sota_scripts/study.py records runs/cpu_study/Hopper-v5/<stamp> --out docs/results/runs/Hopper-v5
    python sota_scripts/study.py aggregate docs/results/runs/Hopper-v5 --out docs/results   # from the records

The CrossQ study (``conf/online/experiment/cpu_study_crossq.yaml``) aggregates the same way into its own CSV::

    python sota_scripts/study.py aggregate runs/cpu_study_crossq/HalfCheetah-v5/<stamp> --out docs/results \
        --csv crossq_study.csv

The offline study (``conf/offline/experiment/cpu_offline_study.yaml``; :mod:`torchrl_atq.analysis.offline_study`)::

    python sota_scripts/atq_sac_offline.py -m experiment=cpu_offline_study                  # ATQ, SAC-N
    python sota_scripts/atq_sac_offline.py -m experiment=cpu_offline_study algo=cql,iql,bc seed=0,1,2
    python sota_scripts/study.py records runs/offline_study/<stamp> --out docs/results/runs/offline
    python sota_scripts/study.py offline docs/results/runs/offline --out docs/results

``offline`` writes ``offline_study.csv`` (one row per run) and ``offline_study_<dataset>/`` (``summary.md``
laid out like the paper's Table 1, ``aggregates.json``, ``curves.png``, ``final.png``); ``records`` and
``resume`` work on offline sweeps too (their unit is updates, ``optim.num_updates``).

``aggregate`` reads every run directory under the paths given (a folder with ``config.yaml`` and a
``summary.json`` or ``checkpoints/``, as ``atq_sac_online.py`` writes them, or the copy of a finished
run's record that ``records`` makes for git) and takes, per run:

* the evaluation history and the counters (frames, updates, wall time over every session of a resumed
  run) from a finished run's ``summary.json`` and ``evaluations.jsonl``; a run without a finished
  summary is read from its latest checkpoint (:func:`torchrl_atq.recipes.run.checkpoint.read_manifest`)
  and refused as unfinished;
* the points per update from the CSV logs (``train/num_points`` per log interval; ``train/cum_points``
  over ``train/updates`` for the run's mean) and the base level ``train/base_level``: the SAC family's
  (``algo=sac``); an algorithm without the ATQ sampler (TD3, DDPG, PPO, RPO) has none (an empty cell).

It refuses, naming the run and what to do: a run without config, checkpoint or evaluations, an unfinished
run (``collector.total_frames`` not reached: resume it first), runs of several environments (one task per
call: the statistics are per task), two runs of one arm with the same seed, runs whose arms differ in
anything but the algorithm and the estimator (networks, batch, learning rates, frames, evaluation
schedule...), runs of one arm whose ``algo`` / ``estimator`` settings or evaluation frames differ,
off-policy arms evaluated at different frames, and fewer than two arms.

An arm is the algorithm and the estimator: for ``algo=sac`` (and the records written before ``algo=``)
the estimator, ``sac``, ``atq`` (adaptive base level), ``qmc<n>`` (plain QMC, n = 2^b points), or
``<kind>`` / ``<kind>-b<b>`` for the other kinds (prefixed by the loss for ``loss=crossq|tqc``); else the
algorithm: ``td3``, ``ddpg``, ``ppo``, ``rpo``. PPO and RPO train on whole batches of
``algo.frames_per_batch`` frames, so they are evaluated at their batch ends (50k frames: 6144, ...,
49152) and their final return is the one at their last whole batch (49,152 frames). Statistics are
computed by rliable (Agarwal et al. 2021; stratified bootstrap, here over the runs of one task): per arm
the IQM of the final evaluation return and of the area under the evaluation-return curve (AUC: the
trapezoid over the run's own evaluation frames, divided by their span, i.e. the mean return over
training, which compares across grids) with 95% percentile CIs; the probability of
improvement of ATQ over every other arm with its CI; performance profiles of the final return; and the
mean return at every evaluation with its CI (the curves, per arm on its own frames). Writes, under ``--out``:

* ``cpu_study.csv``: one row per run (rows of other environments already in the file are kept, this
  environment's are replaced);
* ``cpu_study_<env>/``: ``summary.md`` (the tables, which differences lie inside the CIs, the seeds per
  arm a t-test would need to detect each measured difference, the alpha and entropy of each arm),
  ``aggregates.json``, ``returns.png`` (mean return with 95% CI bands, each arm on its own frames),
  ``points.png`` (points per update and base level over training: the paper's Fig. 6 analogue),
  ``diagnostics.png`` (alpha and entropy over training), ``wall.png`` (wall clock per arm),
  ``profiles.png`` (performance profiles).

``resume`` prints one shell command per run of a sweep that has not reached its frames: the job's own
launch command (its Hydra overrides) with ``hydra.run.dir=<its run dir>``, which continues a run from its
latest checkpoint (a launch in a run dir that holds an unfinished run is its resume), ``restart=true``
added for one killed before its first checkpoint (its records are moved to ``.restarted/``), and one for
every job of the sweep (``multirun.yaml``: ``hydra.sweeper.params`` and the command-line sweeps) that has
no run directory yet. Run them two at a time: ``... | xargs -d '\n' -P 2 -I{} sh -c '{}'`` (``-d '\n'``:
one command per line, quotes left to ``sh``). Launching the whole sweep again with
``hydra.sweep.dir=<its dir>`` does the same in one command. Runs stopped by a fault (a full disk: exit
status 74; a diverged update: 65; their ``summary.json`` says which) are listed apart on stderr, with what
to change first and their command, and left out of the list.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from torchrl_atq.analysis.offline_study import aggregate_offline
from torchrl_atq.analysis.study import StudyError, aggregate, resume_commands, save_records

#: what to do before running again a run that ``resume`` lists apart, per fault of its summary.json
FAULT_ADVICE = {
    "no_space": "free space on its disk, then run its command",
    "diverged": "change its settings (a lower optim.lr, optim.max_grad_norm) and start it over with restart=true",
}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("aggregate", help="CSV, rliable statistics, figures and summary from finished runs")
    p.add_argument("runs", nargs="+", help="run directories or the sweep directory (searched recursively)")
    p.add_argument("--out", required=True, help="output directory (cpu_study.csv and cpu_study_<env>/)")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap resamples (default 2000)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default 0)")
    p.add_argument("--csv", default="cpu_study.csv", help="the study's CSV under --out (default cpu_study.csv)")
    o = sub.add_parser("offline", help="the offline data-fraction study: offline_study.csv, Table-1 summary, figures")
    o.add_argument("runs", nargs="+", help="offline run directories or sweep directories (searched recursively)")
    o.add_argument("--out", required=True, help="output directory (offline_study.csv and offline_study_<dataset>/)")
    o.add_argument("--reps", type=int, default=2000, help="bootstrap resamples (default 2000)")
    o.add_argument("--seed", type=int, default=0, help="seed of the bootstrap (default 0)")
    c = sub.add_parser("records", help="copy the finished runs' small files (no checkpoints) for git")
    c.add_argument("sweep", help="the sweep directory")
    c.add_argument("--out", required=True, help="e.g. docs/results/runs/<env>: the copies go to <out>/<sweep name>/")
    r = sub.add_parser("resume", help="print the commands that finish a stopped sweep")
    r.add_argument("sweep", help="the sweep directory (holding multirun.yaml and the runs)")
    r.add_argument("--python", default="python", help="interpreter in the printed commands")
    args = parser.parse_args(argv)
    try:
        if args.command == "aggregate":
            aggregate(args.runs, Path(args.out), reps=args.reps, seed=args.seed, csv_name=args.csv)
        elif args.command == "offline":
            aggregate_offline(args.runs, Path(args.out), reps=args.reps, seed=args.seed)
        elif args.command == "records":
            copied = save_records(Path(args.sweep), Path(args.out))
            print(f"study.py: {len(copied)} finished run record(s) -> {Path(args.out) / Path(args.sweep).name}")
        else:
            apart: list = []
            commands = resume_commands(Path(args.sweep), python=args.python, apart=apart)
            print("\n".join(commands))
            print(f"study.py: {len(commands)} command(s) left in {args.sweep}", file=sys.stderr)
            for run, fault, status, command in apart:  # not in the list: they would meet the same fault again
                todo = FAULT_ADVICE.get(fault, "see its summary.json")
                print(
                    f"study.py: {run} stopped by a fault ({fault}, exit {status}): {todo}:\n  {command}",
                    file=sys.stderr,
                )
    except StudyError as err:
        print(f"study.py: {err}", file=sys.stderr)
        return err.code
    return 0


if __name__ == "__main__":
    sys.exit(main())
