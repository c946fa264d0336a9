"""The committed HalfCheetah study's SAC and ATQ seed-0 runs, rerun to 10k frames, give the same
evaluations at 5k and 10k frames to the last digit, and the offline study's SAC-N seed-0 run its
scores at 2.5k and 5k updates: a change of the recipes that changes what an existing configuration
computes shows here.

Runs of about 2-4 minutes each on 2 CPU cores, so it is not part of the default suite: run it
before each release or refactor of the recipes with

    ATQ_REPRODUCTION=1 python -m pytest -q tests/test_study_reproduction.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STUDY = ROOT / "docs" / "results" / "runs" / "HalfCheetah-v5" / "20261216-191351"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(
        os.environ.get("ATQ_REPRODUCTION") != "1",
        reason="two 10k-frame HalfCheetah runs (minutes): set ATQ_REPRODUCTION=1 to run them",
    ),
]


def _evaluations(run_dir: Path) -> dict[int, float]:
    rows = [json.loads(line) for line in (run_dir / "evaluations.jsonl").read_text().splitlines() if line.strip()]
    return {int(r["frames"]): r["return"] for r in rows}


@pytest.mark.parametrize("estimator", ["sac", "atq"])
def test_the_committed_seed0_study_runs_reproduce_to_the_last_digit(tmp_path, estimator):
    committed = _evaluations(STUDY / f"{estimator}_seed0")
    run_dir = tmp_path / f"{estimator}_seed0"
    cmd = [
        sys.executable,
        str(ROOT / "sota_scripts" / "atq_sac_online.py"),
        "experiment=cpu_study_halfcheetah",
        f"estimator={estimator}",
        "seed=0",
        "collector.total_frames=10000",
        "progress_bar=false",
        f"hydra.run.dir={run_dir}",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    subprocess.run(cmd, check=True, cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
    rerun = _evaluations(run_dir)
    for frames in (5000, 10000):
        assert rerun[frames] == committed[frames], (estimator, frames, rerun[frames], committed[frames])


OFFLINE_STUDY = ROOT / "docs" / "results" / "runs" / "offline_mr" / "frac1.0"
MEDIUM_REPLAY = ROOT / "data" / "halfcheetah-medium-replay-local.hdf5"


def _offline_evaluations(run_dir: Path) -> dict[int, float]:
    rows = [json.loads(line) for line in (run_dir / "evaluations.jsonl").read_text().splitlines() if line.strip()]
    return {int(r["updates"]): r["normalized_score"] for r in rows}


@pytest.mark.skipif(
    not MEDIUM_REPLAY.is_file(),
    reason="needs data/halfcheetah-medium-replay-local.hdf5 (docs/offline.md: make_dataset.py medium-replay)",
)
def test_the_committed_offline_sac_n_seed0_run_reproduces_to_the_last_digit(tmp_path):
    """The offline study's SAC-N seed-0 run at 100 % of the local medium-replay file, rerun to 5k
    updates: the same normalized scores at 2.5k and 5k (the rerun's final evaluation, at 5k, with the
    5 episodes the committed run's periodic one had: evaluations are seeded by the update count)."""
    committed = _offline_evaluations(OFFLINE_STUDY / "frac1.0_sac_n_seed0")
    run_dir = tmp_path / "sac_n_seed0"
    cmd = [
        sys.executable,
        str(ROOT / "sota_scripts" / "atq_sac_offline.py"),
        "experiment=cpu_offline_study_medium_replay",
        "algo=sac_n",
        "seed=0",
        "dataset.fraction=1.0",
        "optim.num_updates=5000",
        "eval.final_episodes=5",  # the committed run's evaluation at 5k had the periodic 5 episodes
        f"hydra.run.dir={run_dir}",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    subprocess.run(cmd, check=True, cwd=ROOT, env=env, stdout=subprocess.DEVNULL)
    rerun = _offline_evaluations(run_dir)
    for updates in (2500, 5000):
        assert rerun[updates] == committed[updates], (updates, rerun[updates], committed[updates])
