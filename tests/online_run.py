"""A short real run of ``sota_scripts/atq_sac_online.py estimator=sac``, for the tests that need a
recipe checkpoint (make_dataset's policies and buffers, recipes.trained_models, the estimator-accuracy
benchmark). The session fixture ``online_sac_run`` is registered by conftest.py."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: InvertedPendulum-v5, 16x16 networks, 300 frames (200 SAC updates), checkpoints at 100, 200, 300
OVERRIDES = (
    "env=inverted_pendulum",
    "estimator=sac",
    "network.num_cells=16",
    "optim.batch_size=32",
    "collector.total_frames=300",
    "collector.init_random_frames=100",
    "collector.frames_per_batch=100",
    "replay_buffer.size=1000",
    "eval.interval_frames=0",
    "eval.episodes=1",
    "checkpoint.interval_frames=100",
    "checkpoint.keep=3",
    "logger.backend=csv",
    "progress_bar=false",
)


def run_online(run_dir: Path, *overrides: str) -> Path:
    """Run the online recipe into ``run_dir`` (a subprocess, as a user would) and return it."""
    cmd = [
        sys.executable,
        str(ROOT / "sota_scripts" / "atq_sac_online.py"),
        *OVERRIDES,
        *overrides,
        f"hydra.run.dir={run_dir}",
    ]
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONWARNINGS="ignore")
    proc = subprocess.run(cmd, cwd=run_dir.parent, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, f"{' '.join(cmd)}\n{proc.stdout[-2000:]}\n{proc.stderr[-4000:]}"
    return run_dir


@pytest.fixture(scope="session")
def online_sac_run(tmp_path_factory) -> Path:
    """The run directory of one short SAC run of the online recipe (see :data:`OVERRIDES`)."""
    return run_online(tmp_path_factory.mktemp("online") / "run")
