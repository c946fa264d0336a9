"""The CPU-scale study (conf/online/experiment/cpu_study_*.yaml, sota_scripts/study.py).

The slow tests run the Hopper preset itself as a tiny ``-m`` sweep through the online script (joblib, two
jobs; 2 seeds x 3 arms, 300 frames (100 updates), 16-unit networks) and aggregate it with rliable; then they
stop one run
at an earlier checkpoint, delete another, and finish the sweep with the commands ``study.py resume``
prints. The fast tests check the refusals on synthetic runs (real checkpoints, made here).
"""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from conf_dirs import ONLINE_CONF

from torchrl_atq.analysis import study as study_lib

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "seed=0,1",
    "collector.total_frames=300",
    "collector.init_random_frames=200",
    "collector.frames_per_batch=50",
    "replay_buffer.size=1000",
    "eval.interval_frames=100",
    "eval.episodes=1",
    "network.num_cells=16",
    "optim.batch_size=32",
    "checkpoint.interval_frames=100",
    "logger.log_interval_frames=100",
]
REQUIRED = {
    "env",
    "estimator",
    "seed",
    "frames",
    "final_eval_return",
    "auc_eval_return",
    "mean_points_per_update",
    "wall_s",
}


@pytest.fixture(scope="module")
def study():
    return study_lib


@pytest.fixture(scope="module")
def study_cli():
    """The command line, sota_scripts/study.py (a thin parser over torchrl_atq.analysis.study)."""
    spec = importlib.util.spec_from_file_location("study_cli", ROOT / "sota_scripts" / "study.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _env():
    return {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    # rliable and the joblib launcher are in the [test] extra: a missing one (or rliable's arch failing
    # on pandas 3) fails here instead of skipping
    out = tmp_path_factory.mktemp("cpu_study") / "sweep"
    cmd = [
        sys.executable,
        "sota_scripts/atq_sac_online.py",
        "-m",
        "experiment=cpu_study_hopper",
        *TINY,
        f"hydra.sweep.dir={out}",
    ]
    proc = subprocess.run(cmd, cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_tiny_sweep_of_the_preset_aggregates_with_rliable(study, sweep, tmp_path):
    runs = sorted(p.name for p in sweep.iterdir() if (p / "config.yaml").is_file())
    assert runs == ["atq_seed0", "atq_seed1", "qmc_seed0", "qmc_seed1", "sac_seed0", "sac_seed1"]
    cfgs = {name: yaml.safe_load((sweep / name / "config.yaml").read_text()) for name in runs}
    # the preset's arms: b adaptive for ATQ, 2^4 fixed points for QMC, M=5 and beta=0.0007 for all,
    # and everything else identical (networks, batch, learning rates, frames, evaluation)
    assert {n: c["estimator"]["base_level"] for n, c in cfgs.items() if n.startswith(("atq", "qmc"))} == {
        "atq_seed0": "adaptive",
        "atq_seed1": "adaptive",
        "qmc_seed0": 4,
        "qmc_seed1": 4,
    }
    assert {
        (c["estimator"]["max_level"], c["estimator"]["beta"], c["loss"]["actor_critic_dtype"]) for c in cfgs.values()
    } == {(5, 0.0007, None)}
    shared = [{k: v for k, v in c.items() if k not in ("estimator", "seed", "run_label")} for c in cfgs.values()]
    assert all(s == shared[0] for s in shared)

    out = tmp_path / "results"
    out.mkdir()
    with open(out / "cpu_study.csv", "w", newline="") as f:  # a row of another task: kept
        w = csv.DictWriter(f, fieldnames=study.COLUMNS)
        w.writeheader()
        w.writerow({c: ("Other-v0" if c == "env" else "0") for c in study.COLUMNS})
    agg = study.aggregate([sweep], out, reps=200, seed=0)

    rows = _rows(out / "cpu_study.csv")
    assert REQUIRED <= set(rows[0])
    assert [r["env"] for r in rows].count("Other-v0") == 1
    mine = [r for r in rows if r["env"] == "Hopper-v5"]
    assert len(mine) == 6
    assert sorted((r["arm"], r["seed"]) for r in mine) == sorted(
        (a, s) for a in ("sac", "atq", "qmc16") for s in ("0", "1")
    )
    for r in mine:
        assert int(r["frames"]) == 300
        assert all(math.isfinite(float(r[c])) for c in ("final_eval_return", "auc_eval_return", "wall_s"))
        assert float(r["wall_s"]) > 0
        points = float(r["mean_points_per_update"])
        if r["arm"] == "sac":
            assert points == 1.0
        elif r["arm"] == "qmc16":
            assert points == 16.0
        else:  # eq. 9's evaluated points at M=5 lie between b=0 (5.06 expected) and b=4 (32)
            assert 1.0 <= points <= 32.0
    # the CSV's columns are what the run recorded: its checkpoint's evaluations
    atq0 = next(r for r in mine if r["arm"] == "atq" and r["seed"] == "0")
    evals = [yaml.safe_load(line) for line in (sweep / "atq_seed0" / "evaluations.jsonl").read_text().splitlines()]
    assert float(atq0["final_eval_return"]) == pytest.approx(evals[-1]["return"])
    f, r = [e["frames"] for e in evals], [e["return"] for e in evals]
    assert f == [100, 200, 300]
    trapezoid = sum((r[i] + r[i + 1]) / 2 * (f[i + 1] - f[i]) for i in range(len(f) - 1)) / (f[-1] - f[0])
    assert float(atq0["auc_eval_return"]) == pytest.approx(trapezoid)

    for arm in ("sac", "atq", "qmc16"):
        for column in ("final_eval_return", "auc_eval_return"):
            s = agg["arms"][arm][column]
            assert all(math.isfinite(s[k]) for k in ("iqm", "lo", "hi"))
            assert s["lo"] <= s["iqm"] <= s["hi"]
            assert min(s["values"]) <= s["lo"] and s["hi"] <= max(s["values"])
        c = agg["curves"][arm]
        assert len(c["mean"]) == len(agg["curves"]["frames"]) == 3
        assert all(lo <= m <= hi for lo, m, hi in zip(c["lo"], c["mean"], c["hi"], strict=True))
    assert set(agg["improvement"]) == {"atq>sac", "atq>qmc16"}
    for v in agg["improvement"].values():
        for column in ("final_eval_return", "auc_eval_return"):
            assert 0.0 <= v[column]["lo"] <= v[column]["p"] <= v[column]["hi"] <= 1.0
    for arm in ("sac", "atq", "qmc16"):
        fraction = np.array(agg["profiles"][arm]["fraction"])
        assert np.all((0 <= fraction) & (fraction <= 1)) and np.all(np.diff(fraction) <= 0)
    sub = out / "cpu_study_Hopper_v5"
    assert set(agg["power"]) == {"atq>sac", "atq>qmc16"}
    for k, v in agg["power"].items():
        other = k.split(">")[1]
        for column in ("final_eval_return", "auc_eval_return"):
            x = agg["arms"]["atq"][column]["values"]
            y = agg["arms"][other][column]["values"]
            assert v[column]["delta"] == pytest.approx(np.mean(x) - np.mean(y))
            assert v[column]["pooled_sd"] == pytest.approx(np.sqrt((np.var(x, ddof=1) + np.var(y, ddof=1)) / 2))
            n = v[column]["seeds_per_arm"]
            assert n is None or n >= 2
    for arm in ("sac", "atq", "qmc16"):
        d = agg["diagnostics"][arm]
        assert d["alphas"]["last"] > 0 and math.isfinite(d["entropies"]["mean"])
    for name in (
        "returns.png",
        "points.png",
        "diagnostics.png",
        "wall.png",
        "profiles.png",
        "summary.md",
        "aggregates.json",
    ):
        assert (sub / name).stat().st_size > 1000 or name.endswith((".md", ".json")), name
    text = (sub / "summary.md").read_text()
    assert "Only 2 seed(s)" in text
    for pair in ("sac vs atq", "sac vs qmc16", "atq vs qmc16"):
        a, b = pair.split(" vs ")
        assert (
            sum(
                f"IQM {k}: {a} " in line and f" vs {b} " in line for k in ("final", "AUC") for line in text.splitlines()
            )
            == 2
        ), pair
    assert text.count("P(atq > sac)") == 2 and text.count("P(atq > qmc16)") == 2

    # aggregating again replaces this task's rows instead of appending them, and the same bootstrap
    # seed gives the same statistics
    again_agg = study.aggregate([sweep], out, reps=200, seed=0)
    assert len(_rows(out / "cpu_study.csv")) == 7
    for key in ("arms", "improvement", "profiles", "curves", "power"):
        assert again_agg[key] == agg[key], key

    # the records git keeps (no checkpoints) aggregate to the same rows
    copied = study.save_records(sweep, tmp_path / "records")
    assert len(copied) == 6
    kept = {p.relative_to(tmp_path / "records").as_posix() for p in (tmp_path / "records").rglob("*") if p.is_file()}
    assert not any("checkpoints" in k for k in kept)
    assert {
        f"{sweep.name}/atq_seed0/{f}"
        for f in ("config.yaml", "summary.json", "evaluations.jsonl", "logs/scalars/train_cum_points.csv")
    } <= kept
    assert f"{sweep.name}/multirun.yaml" in kept and f"{sweep.name}/provenance.json" in kept
    again = tmp_path / "again"
    again.mkdir()
    study.aggregate([tmp_path / "records"], again, reps=200, seed=0)
    strip = [
        {k: v for k, v in r.items() if k != "run_dir"} for r in _rows(out / "cpu_study.csv") if r["env"] == "Hopper-v5"
    ]
    assert strip == [{k: v for k, v in r.items() if k != "run_dir"} for r in _rows(again / "cpu_study.csv")]
    assert study.resume_commands(tmp_path / "records" / sweep.name) == []


@pytest.mark.slow
def test_resume_prints_the_commands_that_finish_a_stopped_sweep(study, sweep, tmp_path):
    stopped = tmp_path / "stopped"
    shutil.copytree(sweep, stopped)
    assert study.resume_commands(stopped) == []  # a finished sweep: nothing left
    # atq seed 1 "killed" after its 200-frame checkpoint, qmc seed 1 never started
    shutil.rmtree(stopped / "atq_seed1" / "checkpoints" / "step_000000000300")
    (stopped / "atq_seed1" / "checkpoints" / "latest").write_text("step_000000000200")
    shutil.rmtree(stopped / "qmc_seed1")
    with pytest.raises(SystemExit, match="atq_seed1.* is unfinished: its latest checkpoint is at 200 of"):
        study.aggregate([stopped], tmp_path / "refused", reps=200)

    commands = study.resume_commands(stopped, python=sys.executable)
    assert len(commands) == 2
    resume, fresh = commands
    # launching the job again in its run dir is its resume: no resume= and no restart
    assert f"hydra.run.dir={stopped / 'atq_seed1'}" in resume and "estimator=atq" in resume and "seed=1" in resume
    assert "resume=" not in resume and "restart=" not in resume
    assert "estimator=qmc" in fresh and "seed=1" in fresh and f"hydra.run.dir={stopped / 'qmc_seed1'}" in fresh
    assert "experiment=cpu_study_hopper" in fresh and "collector.total_frames=300" in fresh and "seed=0,1" not in fresh

    # exactly as the presets' comments say to run them: one command per line through xargs and sh
    proc = subprocess.run(
        ["xargs", "-d", "\n", "-P", "2", "-I{}", "sh", "-c", "{}"],
        input=resume + "\n",
        cwd=ROOT,
        env=_env(),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "Resumed" in proc.stdout
    assert study.resume_commands(stopped) == [fresh.replace(sys.executable, "python", 1)]
    agg = study.aggregate([stopped], tmp_path / "out", reps=200)
    assert {a: len(v["final_eval_return"]["values"]) for a, v in agg["arms"].items()} == {
        "sac": 2,
        "atq": 2,
        "qmc16": 1,
    }
    row = next(r for r in _rows(tmp_path / "out" / "cpu_study.csv") if r["arm"] == "atq" and r["seed"] == "1")
    assert int(row["frames"]) == 300


# ---------------------------------------------------------------------------------------- refusals
def _run(
    root: Path,
    name: str,
    *,
    kind="atq",
    seed=0,
    env="Hopper-v5",
    total=400,
    frames=400,
    evals=(200, 400),
    cells=16,
    base_level="adaptive",
    checkpoint=True,
    algo=None,
    points=True,
    extra=None,
) -> Path:
    """A run dir as the online script leaves it: config.yaml, a real checkpoint (RunState counters) and
    the CSV logs the study reads. ``algo``: the run's ``algo`` node (``None``: none, as the records written
    before the algo group); ``points``: whether it logged the sampler's points (the SAC family does)."""
    import torch

    from torchrl_atq.recipes.run.checkpoint import Checkpointer
    from torchrl_atq.recipes.run.run_state import RunState

    run = root / name
    (run / "logs" / "scalars").mkdir(parents=True)
    cfg = {
        "seed": seed,
        "env": {"name": env},
        "collector": {"total_frames": total},
        "estimator": {"kind": kind, "max_level": 5, "beta": 0.0007, "base_level": base_level},
        "network": {"num_cells": cells},
        "eval": {"interval_frames": 200},
    }
    if algo is not None:
        cfg["algo"] = algo
    for key, value in (extra or {}).items():  # "section.key": value
        section, _, name = key.rpartition(".")
        node = cfg
        for part in filter(None, section.split(".")):
            node = node.setdefault(part, {})
        node[name] = value
    (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    if points:
        (run / "logs" / "scalars" / "train_cum_points.csv").write_text(f"{frames},{20.0 * frames}\n")
    (run / "logs" / "scalars" / "train_updates.csv").write_text(f"{frames},{float(frames)}\n")
    if checkpoint:
        state = RunState(unit="frames")
        state.start_clock()
        for f in evals:
            state.frames = f
            state.record_eval({"return": float(f + seed)})
        state.frames = frames
        state.save(Checkpointer(run / "checkpoints"), {"net": torch.nn.Linear(1, 1)})
    return run


def _load(study, *runs):
    return [study.load_run(r) for r in runs]


def test_refuses_missing_paths_files_and_unfinished_runs(study, tmp_path):
    with pytest.raises(SystemExit, match="does not exist"):
        study.find_runs([tmp_path / "nope"])
    with pytest.raises(SystemExit, match="no run directories under"):
        study.find_runs([tmp_path])
    with pytest.raises(SystemExit, match="has no config.yaml"):
        study.load_run(tmp_path)
    with pytest.raises(SystemExit, match="neither a finished summary.json nor a readable checkpoint"):
        study.load_run(_run(tmp_path, "nockpt", checkpoint=False))
    with pytest.raises(SystemExit, match="unfinished: its latest checkpoint is at 200 of collector.total_frames=400"):
        study.load_run(_run(tmp_path, "short", frames=200, evals=(200,)))
    with pytest.raises(SystemExit, match="has 1 evaluation"):
        study.load_run(_run(tmp_path, "oneeval", evals=(400,)))
    other = tmp_path / "offline"
    other.mkdir()
    (other / "config.yaml").write_text(yaml.safe_dump({"seed": 0, "dataset": {"name": "x"}}))
    (other / "checkpoints").mkdir()
    with pytest.raises(SystemExit, match="not an online-recipe config"):
        study.load_run(other)
    run = study.load_run(_run(tmp_path, "ok"))
    assert run["arm"] == "atq" and run["mean_points_per_update"] == 20.0
    assert run["auc_eval_return"] == pytest.approx(300.0) and run["final_eval_return"] == 400.0
    with pytest.raises(SystemExit, match="--reps must be >= 100"):
        study.aggregate([tmp_path], tmp_path / "out", reps=10)


def test_refuses_mixed_envs_duplicate_seeds_and_unmatched_arms(study, tmp_path):
    sac = _run(tmp_path, "sac0", kind="sac", base_level=0)
    atq = _run(tmp_path, "atq0")
    assert list(study.check_runs(_load(study, sac, atq))) == ["sac", "atq"]
    with pytest.raises(SystemExit, match="runs of 2 environments .*HalfCheetah-v5, Hopper-v5.*one task per call"):
        study.check_runs(_load(study, sac, atq, _run(tmp_path, "hc", env="HalfCheetah-v5", seed=1)))
    with pytest.raises(SystemExit, match="arm 'atq' has several runs with the same seed: \\{0:"):
        study.check_runs(_load(study, sac, atq, _run(tmp_path, "atq0_again")))
    with pytest.raises(
        SystemExit, match="differ in more than the algorithm and the estimator \\(network.num_cells: 16 vs 64"
    ):
        study.check_runs(_load(study, sac, atq, _run(tmp_path, "big", seed=1, cells=64)))
    with pytest.raises(SystemExit, match="evaluated at different frames"):
        study.check_runs(_load(study, sac, atq, _run(tmp_path, "evals", seed=1, evals=(100, 400))))
    with pytest.raises(SystemExit, match="runs of arm 'qmc16' differ in estimator.beta"):
        q0 = _run(tmp_path, "q0", kind="qmc", base_level=4)
        q1 = _run(tmp_path, "q1", kind="qmc", base_level=4, seed=1)
        cfg = yaml.safe_load((q1 / "config.yaml").read_text())
        cfg["estimator"]["beta"] = 0.001
        (q1 / "config.yaml").write_text(yaml.safe_dump(cfg))
        study.check_runs(_load(study, sac, q0, q1))
    with pytest.raises(SystemExit, match="only one arm \\(atq\\)"):
        study.check_runs(_load(study, atq, _run(tmp_path, "atq1", seed=1)))


def test_a_finished_record_alone_is_read_like_its_checkpoint(study, tmp_path):
    """What git keeps of a finished run (config, summary.json, evaluations.jsonl, CSV logs) gives the
    numbers its checkpoint gives; an unfinished summary falls back to the checkpoint (and is refused)."""
    run = _run(tmp_path / "full", "atq0", evals=(200, 400))
    from_ckpt = study.load_run(run)
    summary = {"finished": True, "frames": 400, "updates": from_ckpt["updates"], "elapsed_s": from_ckpt["wall_s"]}
    (run / "summary.json").write_text(json.dumps(summary))
    (run / "evaluations.jsonl").write_text(
        "".join(json.dumps({"return": float(f), "frames": f}) + "\n" for f in (200, 400))
    )
    record = tmp_path / "record"
    shutil.copytree(run, record / "atq0", ignore=shutil.ignore_patterns("checkpoints"))
    assert study.find_runs([record]) == [record / "atq0"]
    from_record = study.load_run(record / "atq0")
    for key in ("frames", "updates", "final_eval_return", "auc_eval_return", "mean_points_per_update", "wall_s"):
        assert from_record[key] == from_ckpt[key], key
    assert study.resume_commands(record) == []  # finished: nothing to resume
    (record / "atq0" / "summary.json").write_text(json.dumps({**summary, "finished": False, "frames": 200}))
    with pytest.raises(SystemExit, match="neither a finished summary.json nor a readable checkpoint"):
        study.load_run(record / "atq0")
    (record / "atq0" / "summary.json").write_text(json.dumps(summary))
    (record / "atq0" / "evaluations.jsonl").unlink()
    with pytest.raises(SystemExit, match="finished summary.json but no evaluations.jsonl"):
        study.load_run(record / "atq0")


def test_command_line_prints_the_refusal_and_exits_2(study_cli, tmp_path, capsys):
    assert study_cli.main(["aggregate", str(tmp_path / "nope"), "--out", str(tmp_path / "out")]) == 2
    assert "study.py: " in capsys.readouterr().err and not (tmp_path / "out").exists()
    assert study_cli.main(["resume", str(tmp_path / "nope")]) == 2
    assert "is not a directory" in capsys.readouterr().err


# ---------------------------------------------------------------------------------------- presets
@pytest.mark.parametrize(
    "preset, env, returns",
    [
        ("cpu_study_hopper", "Hopper-v5", (200.0, 1500.0)),  # Hopper at 50k frames
        ("cpu_study_halfcheetah", "HalfCheetah-v5", (0.0, 4000.0)),  # HalfCheetah at 50k frames
    ],
)
def test_presets_move_b_inside_the_returns_reached_and_match_qmc_to_atq(preset, env, returns):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from torchrl_atq.estimators import expected_evaluated_points
    from torchrl_atq.scheduler import base_level_for_return

    with initialize_config_dir(config_dir=str(ONLINE_CONF), version_base="1.3"):
        cfgs = {
            arm: OmegaConf.to_container(
                compose("online", overrides=[f"experiment={preset}", f"estimator={arm}"]), resolve=True
            )
            for arm in ("sac", "atq", "qmc")
        }
        bumped = compose("online", overrides=[f"experiment={preset}", "estimator=qmc", "study.qmc_base_level=3"])
    assert bumped.estimator.base_level == 3
    levels = {a: c["estimator"]["base_level"] for a, c in cfgs.items()}
    assert levels == {"sac": 0, "atq": "adaptive", "qmc": levels["qmc"]} and isinstance(levels["qmc"], int)
    rest = [{k: v for k, v in c.items() if k not in ("estimator", "run_label")} for c in cfgs.values()]
    assert rest[0] == rest[1] == rest[2]
    c = cfgs["atq"]
    assert (
        c["env"]["name"] == env and c["collector"]["total_frames"] >= 50_000 and c["loss"]["actor_critic_dtype"] is None
    )
    assert 0 < c["checkpoint"]["interval_frames"] < c["collector"]["total_frames"]
    m, beta, ref = c["estimator"]["max_level"], c["estimator"]["beta"], c["estimator"]["return_reference"]
    b_lo, b_hi = (base_level_for_return(r, m, beta, ref) for r in returns)
    assert b_lo - b_hi >= 2  # eq. 11 moves b by at least two levels over the returns these runs reach
    points = [expected_evaluated_points(m, base_level_for_return(r, m, beta, ref)) for r in np.linspace(*returns, 9)]
    n_qmc = 2 ** cfgs["qmc"]["estimator"]["base_level"]
    assert min(points) <= n_qmc <= max(points)  # the QMC arm's default sits inside ATQ's range
    # matched as the study's table: the committed ATQ runs' measured mean points per update, rounded in log2
    with open(ROOT / "docs" / "results" / "cpu_study.csv", newline="") as f:
        measured = [
            float(r["mean_points_per_update"]) for r in csv.DictReader(f) if r["env"] == env and r["arm"] == "atq"
        ]
    assert len(measured) == 5
    assert abs(math.log2(n_qmc) - math.log2(np.mean(measured))) <= 0.5 + 1e-9


def test_matched_qmc_arm_from_a_second_sweep_is_accepted(study, tmp_path):
    """The two-step flow of the presets: sac/atq at the preset's study.qmc_base_level, then qmc with
    another study.qmc_base_level; that bookkeeping key is not a training setting."""
    sac = _run(tmp_path, "sac0", kind="sac", base_level=0)
    atq = _run(tmp_path, "atq0")
    qmc = _run(tmp_path, "qmc0", kind="qmc", base_level=3)
    for run, level in ((sac, 4), (atq, 4), (qmc, 3)):
        cfg = yaml.safe_load((run / "config.yaml").read_text())
        cfg["study"] = {"qmc_base_level": level, "base_level_of": {"qmc": level}}
        (run / "config.yaml").write_text(yaml.safe_dump(cfg))
    assert sorted(study.check_runs(_load(study, sac, atq, qmc))) == ["atq", "qmc8", "sac"]


# ---------------------------------------------------------------------------------------- algorithms
#: fake runs of the online recipe's other algorithms: their ``algo`` nodes (PPO on 128-frame batches, so a
#: 400-frame run ends at 384 and is evaluated at its batch ends, not on the off-policy arms' 200-frame grid)
TD3 = {"name": "td3", "exploration_noise": 0.1, "policy_noise": 0.2, "noise_clip": 0.5}
PPO = {"name": "ppo", "frames_per_batch": 128, "num_cells": 64}
PPO_EVALS = (128, 256, 384)


def _arms(tmp_path, seeds=(0, 1)):
    """sac, atq (records without an algo node, as the committed ones), td3 and ppo (no sampler, no points)."""
    runs = []
    for seed in seeds:
        runs += [
            _run(tmp_path, f"sac{seed}", kind="sac", base_level=0, seed=seed),
            _run(tmp_path, f"atq{seed}", seed=seed, algo={"name": "sac"}),
            _run(tmp_path, f"td3{seed}", kind="sac", base_level=0, seed=seed, algo=TD3, points=False),
            _run(
                tmp_path,
                f"ppo{seed}",
                kind="sac",
                base_level=0,
                seed=seed,
                algo=PPO,
                points=False,
                frames=384,
                evals=PPO_EVALS,
            ),
        ]
    return runs


def test_the_algorithm_is_part_of_the_arm_and_ppo_has_its_own_grid(study, tmp_path):
    _arms(tmp_path / "runs")
    out = tmp_path / "out"
    agg = study.aggregate([tmp_path / "runs"], out, reps=200, seed=0)
    assert list(agg["arms"]) == ["sac", "atq", "td3", "ppo"]
    assert set(agg["improvement"]) == {"atq>sac", "atq>td3", "atq>ppo"}  # P(ATQ > X) for every other arm
    for v in agg["improvement"].values():
        assert 0.0 <= v["final_eval_return"]["p"] <= 1.0
    rows = _rows(out / "cpu_study.csv")
    assert list(rows[0]) == list(study.COLUMNS) and study.COLUMNS[1] == "algo"
    by = {(r["arm"], r["seed"]): r for r in rows}
    assert {a: by[(a, "0")]["algo"] for a in ("sac", "atq", "td3", "ppo")} == {
        "sac": "sac",
        "atq": "sac",
        "td3": "td3",
        "ppo": "ppo",
    }
    assert by[("atq", "0")]["mean_points_per_update"] == "20.0"
    assert by[("td3", "0")]["mean_points_per_update"] == by[("ppo", "1")]["mean_points_per_update"] == ""
    # PPO on its own frames: the last whole batch is its end, its final return and its AUC's span
    ppo = by[("ppo", "1")]
    assert int(ppo["frames"]) == 384 and int(ppo["num_evals"]) == 3
    assert float(ppo["final_eval_return"]) == 385.0  # the fake returns are frames + seed
    assert float(ppo["auc_eval_return"]) == pytest.approx(256.0 + 1)  # the mean return over 128..384
    assert agg["curves"]["ppo"]["frames"] == list(PPO_EVALS) and len(agg["curves"]["ppo"]["mean"]) == 3
    assert agg["curves"]["td3"]["frames"] == agg["curves"]["frames"] == [200, 400]
    text = (out / "cpu_study_Hopper_v5" / "summary.md").read_text()
    assert "P(atq > td3)" in text and "P(atq > ppo)" in text
    assert "ppo at 384" in text and "sac at 400" in text  # the final return's frames, per arm
    assert "| ppo | 0, 1 | 384 |" in text and "| n/a |" in text


def test_an_algo_sac_run_without_points_is_refused_others_not(study, tmp_path):
    with pytest.raises(SystemExit, match="algo=sac\\) logged no train/cum_points"):
        study.load_run(_run(tmp_path, "sac_nopoints", kind="sac", base_level=0, algo={"name": "sac"}, points=False))
    with pytest.raises(SystemExit, match="algo=sac\\) logged no train/cum_points"):
        study.load_run(_run(tmp_path, "old_nopoints", kind="sac", base_level=0, points=False))  # no algo node: SAC
    run = study.load_run(_run(tmp_path, "td3", kind="sac", base_level=0, algo=TD3, points=False))
    assert run["arm"] == "td3" and run["algo"] == "td3" and run["mean_points_per_update"] is None
    with pytest.raises(SystemExit, match="algo.name='nope' is not an algorithm of the online recipe \\(accepted: sac,"):
        study.load_run(_run(tmp_path, "nope", kind="sac", base_level=0, algo={"name": "nope"}, points=False))
    with pytest.raises(SystemExit, match="latest checkpoint is at 256 of collector.total_frames=400 \\(its last whole"):
        study.load_run(_run(tmp_path, "ppo_short", kind="sac", base_level=0, algo=PPO, points=False, frames=256))


def test_arms_of_other_algorithms_still_share_every_other_setting(study, tmp_path):
    runs = _arms(tmp_path / "runs", seeds=(0,))
    base = _load(study, *runs)
    big = _run(tmp_path, "td3_big", kind="sac", base_level=0, seed=1, algo=TD3, points=False, cells=64)
    with pytest.raises(
        SystemExit, match="differ in more than the algorithm and the estimator \\(network.num_cells: 16 vs 64"
    ):
        study.check_runs(base + _load(study, big))
    noisy = _run(
        tmp_path, "td3_noisy", kind="sac", base_level=0, seed=1, points=False, algo={**TD3, "exploration_noise": 0.2}
    )
    with pytest.raises(SystemExit, match="runs of arm 'td3' differ in algo.exploration_noise"):
        study.check_runs(base + _load(study, noisy))
    late = _run(tmp_path, "td3_late", kind="sac", base_level=0, seed=1, algo=TD3, points=False, evals=(100, 400))
    with pytest.raises(SystemExit, match="arm 'td3'\\) were evaluated at different frames"):
        study.check_runs(base + _load(study, late))


def test_two_ppo_runs_on_different_grids_are_refused(study, tmp_path):
    runs = _arms(tmp_path / "runs", seeds=(0,))
    other = _run(
        tmp_path, "ppo_other", kind="sac", base_level=0, seed=1, algo=PPO, points=False, frames=384, evals=(256, 384)
    )
    with pytest.raises(SystemExit, match="ppo1?.* and .*ppo_other \\(arm 'ppo'\\) were evaluated at different frames"):
        study.check_runs(_load(study, *runs, other))
    # an off-policy arm on another grid than the other off-policy arms is still refused
    td3 = _run(tmp_path, "td3_grid", kind="sac", base_level=0, seed=0, algo=TD3, points=False, evals=(100, 400))
    with pytest.raises(SystemExit, match="the off-policy arms share their evaluation frames"):
        study.check_runs(_load(study, *[r for r in runs if "td3" not in r.name], td3))


# ---------------------------------------------------------------------------------------- fig2
#: experiment=fig2's arms (conf/online/arm/*.yaml): the (algo.name, estimator.kind) pair each one is
FIG2_ARMS = {
    "sac": ("sac", "sac"),
    "atq": ("sac", "atq"),
    "td3": ("td3", "sac"),
    "ddpg": ("ddpg", "sac"),
    "ppo": ("ppo", "sac"),
    "rpo": ("rpo", "sac"),
}
FIG2_ENVS = ("hopper", "halfcheetah", "ant", "walker2d", "humanoidstandup", "humanoid")


def test_fig2_sweeps_six_arms_of_algo_and_estimator_on_six_tasks_and_three_seeds():
    """The paper-scale grid as Hydra's basic sweeper expands it: 6 tasks x 6 arms x 3 seeds = 108 jobs,
    each arm its (algo, estimator) pair, every job a config the online recipe accepts, at 1M frames."""
    from hydra import compose, initialize_config_dir
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    from torchrl_atq.recipes.config import check_online_config

    assert sorted(p.stem for p in (ONLINE_CONF / "arm").glob("*.yaml")) == sorted(FIG2_ARMS)
    with initialize_config_dir(config_dir=str(ONLINE_CONF), version_base="1.3"):
        fig2 = compose("online", overrides=["experiment=fig2"], return_hydra_config=True)
        params = {k: str(v) for k, v in fig2.hydra.sweeper.params.items()}
        assert "estimator" not in params and "algo" not in params  # the arm is the pair, not a product
        parsed = OverridesParser.create().parse_overrides([f"{k}={v}" for k, v in params.items()])
        jobs = [
            dict(o.split("=", 1) for o in job) for batch in BasicSweeper.split_arguments(parsed, None) for job in batch
        ]
        assert len(jobs) == 108 and len({tuple(sorted(j.items())) for j in jobs}) == 108
        assert {j["env"] for j in jobs} == set(FIG2_ENVS) and {j["seed"] for j in jobs} == {"0", "1", "2"}
        assert {j["arm"] for j in jobs} == set(FIG2_ARMS)
        assert "${hydra:runtime.choices.arm}" in _unresolved_subdir(fig2)
        for arm, (algo, kind) in FIG2_ARMS.items():
            for env in ("hopper", "humanoid"):
                cfg = compose("online", overrides=["experiment=fig2", f"arm={arm}", f"env={env}"])
                assert (cfg.algo.name, cfg.estimator.kind) == (algo, kind), arm
                assert cfg.collector.total_frames == 1_000_000 and cfg.estimator.max_level == 10
                check_online_config(cfg)  # the recipe starts it
        # outside the preset, one arm is +arm=<name>: the same pair
        td3 = compose("online", overrides=["+arm=td3"])
        assert (td3.algo.name, td3.estimator.kind) == ("td3", "sac")
    # study.py resume names a never-started job's run dir as the sweep would
    assert study_lib._format_subdir(str(_unresolved_subdir(fig2)), jobs[0]) == (
        f"{jobs[0]['env']}_{jobs[0]['arm']}_seed{jobs[0]['seed']}"
    )


def _unresolved_subdir(cfg) -> str:
    from omegaconf import OmegaConf

    return OmegaConf.to_container(cfg.hydra.sweep, resolve=False)["subdir"]


def test_resume_of_a_fig2_sweep_lists_only_the_job_never_started_under_its_sweep_dir(study, tmp_path):
    """A sweep of two fig2 arms (the multirun.yaml Hydra writes, shortened), one finished: ``resume``
    gives the other one only, in the dir the sweep would have given it. Hydra writes the finished run's
    ``progress_bar=false`` as ``progress_bar=False``: still the same job."""
    sweep = tmp_path / "fig2"
    run = _run(sweep, "hopper_sac_seed0", kind="sac", base_level=0, algo={"name": "sac"}, checkpoint=False)
    (run / "summary.json").write_text(json.dumps({"finished": True, "frames": 400, "updates": 400, "elapsed_s": 1.0}))
    (run / "evaluations.jsonl").write_text("".join(json.dumps({"return": 1.0, "frames": f}) + "\n" for f in (200, 400)))
    (run / ".hydra").mkdir()
    fixed = ["experiment=fig2", "env=hopper", "seed=0"]
    (run / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump([*fixed, "arm=sac", "progress_bar=False"]))
    hydra = {
        "overrides": {"task": [*fixed, "arm=sac,td3", "progress_bar=false"]},
        "sweeper": {"params": {"env": "hopper,halfcheetah", "arm": "sac,atq", "seed": "0,1,2"}},
        "sweep": {"subdir": "${hydra:runtime.choices.env}_${hydra:runtime.choices.arm}_seed${seed}"},
        "job": {"name": "atq_sac_online"},
    }
    (sweep / "multirun.yaml").write_text(yaml.safe_dump({"hydra": hydra}))
    (command,) = study.resume_commands(sweep)
    assert "arm=td3" in command and "progress_bar=false" in command
    assert command.endswith(f"hydra.run.dir={sweep / 'hopper_td3_seed0'}")


def test_a_new_arm_joins_records_written_before_its_settings_existed(study, tmp_path):
    """The committed records predate keys such as eval.num_envs: a new run that holds the value those
    records ran with is compared as equal; another value is refused naming the key."""
    added = {  # what the recipe's config holds today for the keys the committed records lack
        "collector.num_envs": 1,
        "eval.num_envs": 1,
        "eval.video": False,
        "loss.name": "sac",
        "loss.policy_delay": 1,
        "optim.adam_betas": [0.9, 0.999],
        "compile.backend": "inductor",
        "compile.scope": "loss",
        "restart": False,
    }
    old = [_run(tmp_path, "sac0", kind="sac", base_level=0), _run(tmp_path, "atq0")]
    new = _run(tmp_path, "td3_0", kind="sac", base_level=0, algo=TD3, points=False, extra=added)
    assert list(study.check_runs(_load(study, *old, new))) == ["sac", "atq", "td3"]
    other = _run(
        tmp_path,
        "td3_1",
        seed=1,
        kind="sac",
        base_level=0,
        algo=TD3,
        points=False,
        extra={**added, "eval.num_envs": 5},
    )
    with pytest.raises(SystemExit, match="algorithm and the estimator \\(eval.num_envs: 1 vs 5\\)"):
        study.check_runs(_load(study, *old, other))
