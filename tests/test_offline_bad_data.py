"""Bad data met through the offline recipe, as a user meets it: ``train`` of
sota_scripts/atq_sac_offline.py on a D4RL-format file with NaN or inf values, a missing field, or
damaged bytes stops before any update with the reader's message (which file, which field, which row)
and writes no checkpoint and no records. The reader's own checks: tests/test_offline_datasets.py."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import h5py
import numpy as np
import pytest
from conf_dirs import OFFLINE_CONF
from hydra import compose, initialize_config_dir

from torchrl_atq.recipes.data.transitions import DatasetError

ROOT = Path(__file__).resolve().parents[1]
OBS, ACT, ROWS = 17, 6, 300  # HalfCheetah-v5's sizes

_spec = importlib.util.spec_from_file_location("atq_sac_offline_bad_data", ROOT / "sota_scripts" / "atq_sac_offline.py")
offline = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(offline)

TINY = [
    "dataset=local_halfcheetah_medium",
    "dataset.ref_min_score=0.0",
    "dataset.ref_max_score=1.0",
    "network.num_cells=16",
    "network.depth=1",
    "dataset.num_qvalue_nets=2",
    "dataset.max_level=3",
    "optim.batch_size=16",
    "optim.num_updates=2",
    "eval.interval_updates=1",
    "eval.episodes=1",
    "eval.final_episodes=1",
    "eval.max_steps=5",
    "logger.log_interval_updates=1",
    "checkpoint.interval_updates=1",
    "progress_bar=false",
]
RECORDS = ("config.yaml", "checkpoints", "logs", "evaluations.jsonl", "summary.json")


def _fields() -> dict:
    rng = np.random.default_rng(0)
    timeouts = np.zeros(ROWS, bool)
    timeouts[99::100] = True
    return {
        "observations": rng.normal(size=(ROWS, OBS)).astype(np.float32),
        "actions": rng.uniform(-1, 1, size=(ROWS, ACT)).astype(np.float32),
        "rewards": rng.normal(size=ROWS).astype(np.float32),
        "terminals": np.zeros(ROWS, bool),
        "timeouts": timeouts,
    }


def _write(path: Path, fields: dict) -> Path:
    with h5py.File(path, "w") as f:
        for key, value in fields.items():
            f[key] = value
        f["metadata/env_id"] = "HalfCheetah-v5"
    return path


def _train(path: Path, run_dir: Path):
    with initialize_config_dir(config_dir=str(OFFLINE_CONF), version_base="1.3"):
        cfg = compose("offline", overrides=[*TINY, f"dataset.path={path}"])
    return offline.train(cfg, run_dir)


def _with(key, row, value):
    def damage(fields):
        fields[key] = fields[key].copy()
        fields[key][row] = value
        return fields

    return damage


def _without(key):
    def damage(fields):
        del fields[key]
        return fields

    return damage


CASES = {
    "NaN observation": (
        _with("observations", 7, np.nan),
        r"field 'observations' has NaN/inf values \(first at index \(7",
    ),
    "inf reward": (_with("rewards", 42, np.inf), r"field 'rewards' has NaN/inf values \(first at index \(42"),
    "-inf action": (_with("actions", 250, -np.inf), r"field 'actions' has NaN/inf values \(first at index \(250"),
    "missing terminals": (_without("terminals"), r"missing field 'terminals'"),
    "missing actions": (_without("actions"), r"missing field 'actions'"),
}


@pytest.mark.parametrize("case", CASES)
def test_bad_values_or_fields_stop_train_before_any_update(tmp_path, case):
    damage, message = CASES[case]
    path = _write(tmp_path / "data.hdf5", damage(_fields()))
    with pytest.raises(DatasetError, match=r"data\.hdf5: " + message):
        _train(path, tmp_path / "run")
    assert not [name for name in RECORDS if (tmp_path / "run" / name).exists()]


@pytest.mark.parametrize("damage", ["headers overwritten", "cut short", "not HDF5"])
def test_a_damaged_file_stops_train_with_the_readers_message(tmp_path, damage):
    path = _write(tmp_path / "data.hdf5", _fields())
    data = bytearray(path.read_bytes())
    if damage == "headers overwritten":  # the object headers: h5py's 'bad local heap signature'
        data[200:800] = b"\xab" * 600
    elif damage == "cut short":
        data = data[: len(data) // 2]
    else:
        data = bytearray(b"observations,actions,rewards\n" * 20)
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=r"data\.hdf5: not a readable HDF5 file") as err:
        _train(path, tmp_path / "run")
    assert err.value.__cause__ is None  # the reader's message, not h5py's traceback
    assert not [name for name in RECORDS if (tmp_path / "run" / name).exists()]


def test_the_same_file_undamaged_trains_and_checkpoints(tmp_path):
    """The control: the file the cases above damage runs through ``train`` to its checkpoints."""
    summary = _train(_write(tmp_path / "data.hdf5", _fields()), tmp_path / "run")
    assert summary["finished"] and summary["updates"] == 2
    assert sorted(p.name for p in (tmp_path / "run" / "checkpoints").glob("step_*"))
    assert all((tmp_path / "run" / name).exists() for name in RECORDS)
