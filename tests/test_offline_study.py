"""The offline data-fraction study (conf/offline/experiment/cpu_offline_study.yaml, ``study.py offline``).

The slow test runs the preset itself as a tiny ``-m`` sweep through the offline script (joblib, two jobs;
ATQ, SAC-N and BC x 2 seeds x 2 fractions of a HalfCheetah-v5 file made here, 60 updates, 16-unit
networks), copies the records as ``study.py records`` does, aggregates them with rliable and checks the
CSV, the Table-1 summary and the refusals on edited copies; then it deletes one run and finishes the
sweep with the command ``study.py resume`` prints.
"""

from __future__ import annotations

import copy
import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy import stats

from torchrl_atq.analysis import offline_study
from torchrl_atq.analysis.study import StudyError, resume_commands, save_records
from torchrl_atq.recipes.data.rollouts import collect_episodes, episodes_to_rows
from torchrl_atq.recipes.data.writers import write_d4rl_hdf5
from torchrl_atq.recipes.run.provenance import code_commit

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow

TINY = [
    "network.num_cells=16",
    "dataset.num_qvalue_nets=3",
    "dataset.max_level=3",
    "optim.batch_size=32",
    "optim.num_updates=60",
    "eval.interval_updates=20",
    "eval.episodes=1",
    "eval.final_episodes=1",
    "eval.max_steps=20",
    "logger.log_interval_updates=10",
    "checkpoint.interval_updates=20",
]
SWEEP = ["algo=atq,sac_n,bc", "dataset.fraction=0.5,1.0", "seed=0,1"]


def _env():
    return {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}


@pytest.fixture(scope="module")
def data_file(tmp_path_factory):
    """4 HalfCheetah-v5 episodes (4000 transitions) of a fixed noisy policy, with reference returns."""
    rng = np.random.default_rng(5)

    def act(obs):
        return np.clip(0.5 * np.tanh(obs[:, :6]) + 0.2 * rng.standard_normal((len(obs), 6)), -1.0, 1.0)

    episodes = collect_episodes("HalfCheetah-v5", 4000, seed=5, act_fn=act)
    path = tmp_path_factory.mktemp("data") / "hc-medium.hdf5"
    meta = {"env_id": "HalfCheetah-v5", "ref_min_score": -300.0, "ref_max_score": 1800.0}
    write_d4rl_hdf5(path, metadata=meta, **episodes_to_rows(episodes))
    return path


@pytest.fixture(scope="module")
def sweep(tmp_path_factory, data_file):
    out = tmp_path_factory.mktemp("offline_study") / "sweep"
    cmd = [
        sys.executable,
        "sota_scripts/atq_sac_offline.py",
        "-m",
        "experiment=cpu_offline_study",
        *TINY,
        *SWEEP,
        f"dataset.path={data_file}",
        f"hydra.sweep.dir={out}",
    ]
    proc = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_tiny_sweep_of_the_preset_gives_the_table_and_csv(sweep, tmp_path):
    runs = sorted(p.name for p in sweep.iterdir() if (p / "config.yaml").is_file())
    assert len(runs) == 12 and "frac0.5_bc_seed1" in runs and "frac1.0_atq_seed0" in runs
    cfgs = {n: yaml.safe_load((sweep / n / "config.yaml").read_text()) for n in runs}
    # the preset's M, beta and critics for the SAC-N family; the same networks / batch / updates for all
    assert {(c["dataset"]["max_level"], c["dataset"]["beta"]) for c in cfgs.values()} == {(3, 0.001)}
    assert {
        (c["network"]["num_cells"], c["optim"]["batch_size"], c["optim"]["num_updates"]) for c in cfgs.values()
    } == {(16, 32, 60)}

    records = tmp_path / "records"
    copied = save_records(sweep, records)
    assert len(copied) == 12 and not any((p / "checkpoints").exists() for p in copied)
    provenance = json.loads((records / sweep.name / "provenance.json").read_text())
    assert provenance["source"] == f"runs/{sweep.name}"  # outside the checkout: by its name, no machine path
    # each copied summary names its record, not the dir it was trained in
    assert all(json.loads((p / "summary.json").read_text())["run_dir"] == str(p) for p in copied)
    # the sweep dir lies outside any checkout: the commit is the one the runs recorded for their code
    assert provenance["commit"] == code_commit() == json.loads((copied[0] / "summary.json").read_text())["code_commit"]

    out = tmp_path / "results"
    out.mkdir()
    with open(out / "offline_study.csv", "w", newline="") as f:  # a row of another dataset: kept
        w = csv.DictWriter(f, fieldnames=offline_study.OFFLINE_COLUMNS)
        w.writeheader()
        w.writerow({c: ("other-data" if c == "dataset" else "0") for c in offline_study.OFFLINE_COLUMNS})
    agg = offline_study.aggregate_offline([records], out, reps=200, seed=0)

    rows = _rows(out / "offline_study.csv")
    assert list(rows[0])[:8] == [
        "dataset",
        "fraction",
        "algo",
        "seed",
        "updates",
        "final_normalized_score",
        "mean_points_per_update",
        "wall_s",
    ]
    assert [r["dataset"] for r in rows].count("other-data") == 1
    mine = [r for r in rows if r["dataset"] == "local-halfcheetah-medium"]
    assert sorted((r["fraction"], r["algo"], r["seed"]) for r in mine) == sorted(
        (f, a, s) for f in ("0.5", "1.0") for a in ("atq", "sac_n", "bc") for s in ("0", "1")
    )
    for r in mine:  # each row is its run's own summary
        summary = json.loads((sweep / Path(r["run_dir"]).name / "summary.json").read_text())
        assert float(r["final_normalized_score"]) == pytest.approx(summary["final_normalized_score"])
        assert int(r["updates"]) == 60 and float(r["wall_s"]) > 0
        assert 100 * (summary["final_return"] + 300.0) / 2100.0 == pytest.approx(summary["final_normalized_score"])
        if r["algo"] == "bc":
            assert r["mean_points_per_update"] == ""  # no point sets outside the SAC-N family
        elif r["algo"] == "sac_n":
            assert float(r["mean_points_per_update"]) == 1.0
        else:  # ATQ: between the base level's 2^0 and the top level's 2^3 points
            assert 1.0 <= float(r["mean_points_per_update"]) <= 8.0

    # the statistics are rliable's IQM (scipy's 25%-trimmed mean) over the rows of each arm
    full = agg["fractions"]["1"]
    for algo in ("atq", "sac_n", "bc"):
        values = [float(r["final_normalized_score"]) for r in mine if r["fraction"] == "1.0" and r["algo"] == algo]
        cell = full["arms"][algo]["final_normalized_score"]
        assert cell["iqm"] == pytest.approx(stats.trim_mean(values, 0.25))
        assert cell["lo"] <= cell["iqm"] <= cell["hi"]
    p = full["improvement"]["atq>sac_n"]["final_normalized_score"]
    assert 0.0 <= p["lo"] <= p["p"] <= p["hi"] <= 1.0
    assert len(full["curves"]["atq"]["mean"]) == 3  # evaluations at 20, 40 (every 20 updates) and the final one at 60
    text = (out / "offline_study_local_halfcheetah_medium" / "summary.md").read_text()
    assert "| data fraction | atq | sac_n | bc | P(ATQ > SAC-N) |" in text
    assert "| 50% |" in text and "| 100% |" in text
    assert (out / "offline_study_local_halfcheetah_medium" / "curves.png").stat().st_size > 0
    assert (out / "offline_study_local_halfcheetah_medium" / "final.png").stat().st_size > 0
    # the command line: the same call through sota_scripts/study.py offline
    import importlib.util

    spec = importlib.util.spec_from_file_location("study_cli_offline", ROOT / "sota_scripts" / "study.py")
    cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cli)
    assert cli.main(["offline", str(records), "--out", str(tmp_path / "cli"), "--reps", "200"]) == 0
    assert _rows(tmp_path / "cli" / "offline_study.csv") == mine
    # the same aggregation from the sweep itself (runs with checkpoints) and from the records
    again = offline_study.aggregate_offline([sweep], tmp_path / "again", reps=200, seed=0)
    assert again["fractions"]["1"]["arms"] == full["arms"]


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("checkpoints"))
    return dst


def _edit_config(run_dir: Path, edit) -> dict:
    """Rewrite ``run_dir``'s config.yaml with ``edit(cfg)`` applied in place; returns the config as it was."""
    cfg_path = run_dir / "config.yaml"
    cfg = yaml.safe_load(cfg_path.read_text())
    before = copy.deepcopy(cfg)
    edit(cfg)
    cfg_path.write_text(yaml.safe_dump(cfg))
    return before


def test_refuses_what_is_not_one_finished_study(sweep, tmp_path):
    base = tmp_path / "base"
    for name in ("frac1.0_atq_seed0", "frac1.0_sac_n_seed0"):
        _copy(sweep / name, base / name)
    offline_study.aggregate_offline([base], tmp_path / "ok", reps=100, seed=0)  # two algorithms: accepted

    dup = tmp_path / "dup"
    shutil.copytree(base, dup)
    _copy(sweep / "frac1.0_atq_seed0", dup / "again")
    with pytest.raises(StudyError, match="two runs of atq at fraction 1 with seed 0"):
        offline_study.aggregate_offline([dup], tmp_path / "o1", reps=100)

    changed = tmp_path / "changed"
    shutil.copytree(base, changed)
    _edit_config(changed / "frac1.0_sac_n_seed0", lambda cfg: cfg["network"].update(num_cells=32))
    with pytest.raises(StudyError, match=r"differ in more than the algorithm \(network.num_cells: 16 vs 32"):
        offline_study.aggregate_offline([changed], tmp_path / "o2", reps=100)

    single = tmp_path / "single"
    _copy(sweep / "frac1.0_atq_seed0", single / "a")
    _copy(sweep / "frac1.0_atq_seed1", single / "b")
    with pytest.raises(StudyError, match="only one algorithm"):
        offline_study.aggregate_offline([single], tmp_path / "o3", reps=100)

    unfinished = tmp_path / "unfinished"
    shutil.copytree(base, unfinished)
    summary_path = unfinished / "frac1.0_atq_seed0" / "summary.json"
    summary = json.loads(summary_path.read_text())
    summary_path.write_text(json.dumps({**summary, "finished": False}))
    with pytest.raises(StudyError, match="is unfinished"):
        offline_study.aggregate_offline([unfinished], tmp_path / "o4", reps=100)

    with pytest.raises(StudyError, match="--reps must be >= 100"):
        offline_study.aggregate_offline([base], tmp_path / "o5", reps=10)


def test_a_record_from_before_a_setting_existed_joins_runs_that_hold_its_old_value(sweep, tmp_path):
    """The committed offline records predate the compile group and eval.num_envs / eval.video: a record
    without those keys is compared as if it held the value it ran with (analysis.study.RECORD_DEFAULTS),
    and a new run with another value is still refused, naming the key."""
    old = tmp_path / "old"
    for name in ("frac1.0_atq_seed0", "frac1.0_sac_n_seed0"):
        _copy(sweep / name, old / name)

    def drop_new_keys(cfg):
        del cfg["compile"], cfg["eval"]["num_envs"], cfg["eval"]["video"]

    before = _edit_config(old / "frac1.0_sac_n_seed0", drop_new_keys)
    assert before["compile"]["compile"] is False and before["eval"]["num_envs"] == 1
    offline_study.aggregate_offline([old], tmp_path / "ok", reps=100, seed=0)

    other = tmp_path / "other"
    shutil.copytree(old, other)
    _edit_config(other / "frac1.0_atq_seed0", lambda cfg: cfg["eval"].update(num_envs=2))
    with pytest.raises(StudyError, match=r"differ in more than the algorithm \(eval.num_envs: 2 vs 1"):
        offline_study.aggregate_offline([other], tmp_path / "o1", reps=100)


def test_resume_finishes_a_sweep_with_a_missing_run(sweep, tmp_path):
    stopped = tmp_path / sweep.name
    shutil.copytree(sweep, stopped)
    shutil.rmtree(stopped / "frac0.5_bc_seed1")  # a job that never ran
    commands = resume_commands(stopped, python=sys.executable)
    assert len(commands) == 1
    assert "sota_scripts/atq_sac_offline.py" in commands[0] and "algo=bc" in commands[0]
    assert f"hydra.run.dir={stopped / 'frac0.5_bc_seed1'}" in commands[0]
    proc = subprocess.run(commands[0], shell=True, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert resume_commands(stopped, python=sys.executable) == []
    redone = json.loads((stopped / "frac0.5_bc_seed1" / "summary.json").read_text())
    original = json.loads((sweep / "frac0.5_bc_seed1" / "summary.json").read_text())
    assert redone["final_return"] == original["final_return"]  # the same run, rerun from its overrides
