"""The offline recipe end to end: short real runs of sota_scripts/atq_sac_offline.py on files made
here (HalfCheetah-v5 sizes) by sota_scripts/make_dataset.py, config errors, kill-and-resume
(make_dataset.py itself: tests/test_make_dataset.py)."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from conf_dirs import OFFLINE_CONF
from hydra import compose, initialize_config_dir

from torchrl_atq.recipes.config import ConfigError
from torchrl_atq.recipes.data.transitions import DatasetError
from torchrl_atq.recipes.run.checkpoint import CheckpointError
from torchrl_atq.recipes.run.logging import read_scalars

ROOT = Path(__file__).resolve().parents[1]
CONF = str(OFFLINE_CONF)
OBS, ACT = 17, 6  # HalfCheetah-v5

pytestmark = pytest.mark.slow


def _load_script(name):
    spec = importlib.util.spec_from_file_location(name, ROOT / "sota_scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


offline = _load_script("atq_sac_offline")
make_dataset = _load_script("make_dataset")

# small and fast: every piece of the real pipeline, tiny sizes
TINY = [
    "network.num_cells=32",
    "network.depth=2",
    "dataset.num_qvalue_nets=3",
    "dataset.max_level=3",
    "optim.batch_size=32",
    "eval.episodes=1",
    "eval.final_episodes=2",
    "eval.max_steps=30",
    "logger.log_interval_updates=5",
    "progress_bar=false",
    "checkpoint.interval_updates=0",
]


@pytest.fixture(scope="module")
def cheetah_file(tmp_path_factory):
    """A small HalfCheetah-v5 file written the way make_dataset.py writes them (random policy)."""
    path = tmp_path_factory.mktemp("data") / "hc-random.hdf5"
    make_dataset.main(
        ["random", "--env", "HalfCheetah-v5", "--steps", "1200", "--out", str(path), "--seed", "1", "--num-envs", "1"]
    )
    return path


def _cfg(*overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose(config_name="offline", overrides=list(overrides))


def test_configs_compose_with_paper_and_corl_settings():
    expected = {
        "halfcheetah_medium": (0.0000667, 10, "HalfCheetah-v5"),
        "halfcheetah_medium_replay": (0.0000667, 10, "HalfCheetah-v5"),
        "hopper_medium_replay": (0.0003, 200, "Hopper-v5"),
        "walker2d_medium_replay": (0.0003, 20, "Walker2d-v5"),
    }
    for name, (beta, critics, env) in expected.items():
        cfg = _cfg(f"dataset={name}")
        assert cfg.estimator.beta == beta and cfg.estimator.max_level == 8
        assert cfg.network.num_qvalue_nets == critics and cfg.network.depth == 3 and cfg.network.num_cells == 256
        assert cfg.env.name == env and cfg.dataset.source == "d4rl"
        assert cfg.optim.actor_lr == cfg.optim.critic_lr == 3e-4 and cfg.optim.batch_size == 256
    cfg = _cfg("dataset=hopper_medium_replay", "dataset.num_qvalue_nets=5", "estimator=sac", "dataset.max_level=4")
    assert cfg.network.num_qvalue_nets == 5 and cfg.estimator.kind == "sac" and cfg.estimator.max_level == 4


def test_data_fraction_preset():
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose(config_name="offline", overrides=["experiment=data_fraction"], return_hydra_config=True)
    params = cfg.hydra.sweeper.params
    assert params["dataset.fraction"] == "0.1,0.3,0.5" and params.algo == "atq,sac_n"
    assert cfg.eval.final_episodes == 100


def test_config_errors_list_every_problem(tmp_path):
    cfg = _cfg(
        "dataset.source=hdf5",
        "dataset.path=null",
        "dataset.fraction=0",
        "optim.num_updates=0",
        "scheduler.feed=never",
        "dataset.ref_min_score=1.0",
    )
    with pytest.raises(ConfigError) as err:
        offline.train(cfg, tmp_path)
    msg = str(err.value)
    for part in (
        "dataset.path must name a D4RL-format .hdf5 file",
        "dataset.fraction must be a finite number > 0",
        "optim.num_updates must be an integer >= 1",
        "scheduler.feed must be one of 'eval', 'dataset'",
        "dataset.ref_min_score and dataset.ref_max_score must be set together",
    ):
        assert part in msg
    with pytest.raises(ConfigError, match="dataset.source must be one of 'hdf5', 'minari', 'd4rl'"):
        offline.train(_cfg("dataset.source=csv"), tmp_path)


def test_missing_logger_package_fails_at_config_time(tmp_path, monkeypatch):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else real(name, *a))
    with pytest.raises(
        ConfigError,
        match=r"logger.backend='wandb' needs the 'wandb' package, which is not "
        r"installed: pip install -e \"\.\[wandb\]\"",
    ):
        offline.train(_cfg("logger.backend=wandb"), tmp_path / "run")
    assert not (tmp_path / "run").exists()  # nothing was built or written


def test_actor_critic_call_is_checked_and_passed_to_the_loss(tmp_path, cheetah_file, monkeypatch):
    with pytest.raises(ConfigError, match="loss.actor_critic_call must be one of 'auto', "):
        offline.train(_cfg("loss.actor_critic_call=fast"), tmp_path / "bad")
    seen = []
    from torchrl_atq.recipes.algorithms import sac_n  # algo=atq's module builds the loss

    real = sac_n.make_atq_loss
    monkeypatch.setattr(sac_n, "make_atq_loss", lambda *a, **kw: seen.append(kw["actor_critic_call"]) or real(*a, **kw))
    offline.train(
        _cfg(
            "dataset=local_halfcheetah_medium",
            f"dataset.path={cheetah_file}",
            *TINY,
            "optim.num_updates=2",
            "eval.interval_updates=1",
            "loss.actor_critic_call=loop",
        ),
        tmp_path / "ok",
    )
    assert seen == ["loop"]


def test_wrong_env_for_dataset_is_a_clear_error(tmp_path, cheetah_file):
    cfg = _cfg("dataset=local_halfcheetah_medium", f"dataset.path={cheetah_file}", "dataset.env_name=Hopper-v5", *TINY)
    with pytest.raises(
        DatasetError,
        match=r"hc-random\.hdf5: field 'observations' has observation size 17 "
        r"but the environment of Hopper-v5 observes 11",
    ):
        offline.train(cfg, tmp_path)


@pytest.mark.parametrize("estimator", ["atq", "sac"])
def test_short_offline_run(tmp_path, cheetah_file, estimator, monkeypatch):
    units = []

    class Bar(offline.ProgressBar):
        def __init__(self, *args, **kwargs):
            units.append(kwargs.get("unit"))
            super().__init__(*args, **kwargs)

    monkeypatch.setattr(offline, "ProgressBar", Bar)
    cfg = _cfg(
        "dataset=local_halfcheetah_medium",
        f"dataset.path={cheetah_file}",
        f"estimator={estimator}",
        "optim.num_updates=20",
        "eval.interval_updates=10",
        *TINY,
    )
    t0 = time.perf_counter()
    summary = offline.train(cfg, tmp_path)
    # the wall clock starts with the run (it started at import before), the bar counts updates
    assert 0 < summary["wall_s_this_session"] <= time.perf_counter() - t0 + 0.1
    assert units == ["update"] and summary["finished"] and summary["updates_this_session"] == 20
    assert summary["updates"] == 20 and summary["estimator"] == estimator
    assert "estimator:\n  kind: " + estimator in (tmp_path / "config.yaml").read_text()  # for plot.py
    assert summary["transitions"] == 1200 - 2  # rows 999 (time limit) and 1199 (the cut) are timeouts: skipped
    assert summary["ref_origin"] == "metadata" and summary["ref_min_score"] == pytest.approx(-280.178953)
    evals = [json.loads(line) for line in (tmp_path / "evaluations.jsonl").read_text().splitlines()]
    assert [e["updates"] for e in evals] == [10, 20] and evals[-1]["episodes"] == 2
    for e in evals:
        assert e["normalized_score"] == pytest.approx(100 * (e["return"] + 280.178953) / (12135.0 + 280.178953))
    scalars = read_scalars(tmp_path / "logs")
    assert [s for s, _ in scalars["train_loss_qvalue"]] == [5, 10, 15, 20]
    if estimator == "atq":
        # M=3, the base level starts at M-1=2, then eq. 11 from the evaluation return (about 0 here: b=2)
        assert evals[0]["base_level"] == 2
        assert summary["mean_points_per_update"] == 8.0  # b = M-1: xi = 1 always, 2^3 points, all weighted
    else:
        assert summary["mean_points_per_update"] == 1.0 and evals[0]["base_level"] is None


def test_base_level_follows_the_latest_evaluation_return(tmp_path, cheetah_file, monkeypatch):
    """scheduler.feed=eval: eq. 11 is applied to each evaluation's mean return."""
    returns = iter([6000.0, 40000.0, 0.0])

    def fake_evaluate(env, policy, num_episodes, max_steps, video=None):
        r = next(returns)
        return {"return": r, "return_std": 0.0, "length": 1.0, "returns": [r]}

    monkeypatch.setattr(offline, "evaluate", fake_evaluate)
    cfg = _cfg(
        "dataset=local_halfcheetah_medium",
        f"dataset.path={cheetah_file}",
        "optim.num_updates=30",
        "eval.interval_updates=10",
        *TINY,
        "dataset.max_level=6",
        "dataset.beta=0.0001",
    )
    offline.train(cfg, tmp_path)
    evals = [json.loads(line) for line in (tmp_path / "evaluations.jsonl").read_text().splitlines()]
    # b = min(5, floor(5 exp(-1e-4 R) + 1/2)): R=6000 -> 3, R=40000 -> 0, R=0 -> 5
    assert [e["base_level"] for e in evals] == [3, 0, 5]
    scalars = dict(read_scalars(tmp_path / "logs")["train_base_level"])
    assert scalars[10] == 5 and scalars[15] == 3 and scalars[25] == 0


def _script_cmd(run_dir, path, updates):
    return [
        sys.executable,
        str(ROOT / "sota_scripts" / "atq_sac_offline.py"),
        "dataset=local_halfcheetah_medium",
        *TINY,
        f"dataset.path={path}",
        f"optim.num_updates={updates}",
        "eval.interval_updates=50",
        "checkpoint.interval_updates=50",
        f"hydra.run.dir={run_dir}",
    ]


@pytest.mark.slow
def test_killed_run_resumes_to_the_same_end(tmp_path, cheetah_file):
    """SIGKILL after the first checkpoint, resume: ends at exactly num_updates with nothing logged
    twice, and the same networks as an uninterrupted run (RNG states, optimizers, counters)."""
    updates = 150
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    ref_dir, run_dir = tmp_path / "ref", tmp_path / "killed"
    proc = subprocess.Popen(
        _script_cmd(run_dir, cheetah_file, updates),
        env=env,
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    latest = run_dir / "checkpoints" / "latest"  # written after the first complete checkpoint
    while not latest.exists() and proc.poll() is None:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    assert not (run_dir / "summary.json").exists()
    resumed = subprocess.Popen(
        _script_cmd(tmp_path / "unused", cheetah_file, updates) + [f"resume={run_dir}"],
        env=env,
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    # meanwhile, the same run uninterrupted, in this process
    ref_dir.mkdir()
    offline.train(_cfg(*_script_cmd(ref_dir, cheetah_file, updates)[2:-1]), ref_dir)
    assert resumed.wait() == 0, resumed.stderr.read().decode()[-3000:]
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["updates"] == updates
    evals = [json.loads(line) for line in (run_dir / "evaluations.jsonl").read_text().splitlines()]
    assert [e["updates"] for e in evals] == list(range(50, updates + 1, 50))
    ref_evals = [json.loads(line) for line in (ref_dir / "evaluations.jsonl").read_text().splitlines()]
    assert evals == ref_evals  # evaluations are seeded by the update count: identical rollouts
    steps = [s for s, _ in read_scalars(run_dir / "logs")["train_loss_qvalue"]]
    assert steps == list(range(5, updates + 1, 5))
    a = torch.load(run_dir / "checkpoints" / f"step_{updates:012d}" / "state.pt", weights_only=True)
    b = torch.load(ref_dir / "checkpoints" / f"step_{updates:012d}" / "state.pt", weights_only=True)
    assert a["counters"]["updates"] == b["counters"]["updates"] == updates
    same = {k: v for k, v in a["counters"].items() if k != "elapsed_s"}  # the wall clock differs
    assert same == {k: v for k, v in b["counters"].items() if k != "elapsed_s"}
    assert a["loss"].keys() == b["loss"].keys()
    for key in a["loss"]:
        if isinstance(a["loss"][key], torch.Tensor):
            assert torch.equal(a["loss"][key], b["loss"][key]), key
    # resuming a finished run, or with other settings, is refused with the reason
    overrides = _script_cmd(ref_dir, cheetah_file, updates)[2:-1] + [f"resume={ref_dir}"]
    with pytest.raises(CheckpointError, match="already >= optim.num_updates=150: the run is finished"):
        offline.train(_cfg(*overrides), ref_dir)
    with pytest.raises(CheckpointError, match="does not match this run: network.num_cells: checkpoint 32, this run 64"):
        offline.train(_cfg(*overrides, "network.num_cells=64", "optim.num_updates=300"), ref_dir)
    other = tmp_path / "other.hdf5"
    make_dataset.main(
        ["random", "--env", "HalfCheetah-v5", "--steps", "1200", "--out", str(other), "--seed", "2", "--num-envs", "1"]
    )
    with pytest.raises(CheckpointError, match="dataset.fingerprint"):
        offline.train(_cfg(*overrides, f"dataset.path={other}", "optim.num_updates=300"), ref_dir)


def test_sigterm_saves_a_checkpoint_and_the_run_resumes(tmp_path, cheetah_file, monkeypatch):
    real_evaluate = offline.evaluate
    calls = []

    def evaluate_then_sigterm(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGTERM)  # as a cluster scheduler would, mid-run
        return real_evaluate(*args, **kwargs)

    monkeypatch.setattr(offline, "evaluate", evaluate_then_sigterm)
    overrides = [
        "dataset=local_halfcheetah_medium",
        *TINY,
        f"dataset.path={cheetah_file}",
        "optim.num_updates=40",
        "eval.interval_updates=10",
    ]
    out = offline.train(_cfg(*overrides), tmp_path)
    assert (out["finished"], out["interrupted"], out["updates"]) == (False, "SIGTERM", 10)
    assert json.loads((tmp_path / "summary.json").read_text())["finished"] is False
    assert (tmp_path / "checkpoints" / "step_000000000010" / "manifest.json").is_file()
    summary = offline.train(_cfg(*overrides, f"resume={tmp_path}"), tmp_path)
    assert summary["updates"] == 40
    evals = [json.loads(line) for line in (tmp_path / "evaluations.jsonl").read_text().splitlines()]
    assert [e["updates"] for e in evals] == [10, 20, 30, 40]


def test_minari_source_run_with_base_level_fed_by_the_dataset(tmp_path):
    """dataset.source=minari end to end, and scheduler.feed=dataset (eq. 11 on the data's mean return)."""
    pytest.importorskip("minari")
    from torchrl_atq import base_level_for_return
    from torchrl_atq.recipes.data.writers import write_minari

    rng = np.random.default_rng(0)
    episodes = []
    for t in (40, 60):
        episodes.append(
            {
                "observations": rng.normal(size=(t + 1, OBS)),
                "actions": rng.uniform(-1, 1, (t, ACT)),
                "rewards": rng.normal(50.0, 1.0, size=t),
                "terminations": np.zeros(t, bool),
                "truncations": np.r_[np.zeros(t - 1, bool), [True]],
            }
        )
    write_minari(
        "local/halfcheetah/tiny-v0",
        episodes,
        env_id="HalfCheetah-v5",
        ref_min_score=0.0,
        ref_max_score=5000.0,
        root=tmp_path / "store",
    )
    cfg = _cfg(
        "dataset=minari_halfcheetah_medium",
        *TINY,
        "dataset.dataset_id=local/halfcheetah/tiny-v0",
        f"dataset.root={tmp_path / 'store'}",
        "scheduler.feed=dataset",
        "eval.interval_updates=0",
        "optim.num_updates=10",
        "dataset.max_level=6",
        "dataset.beta=0.0003",
    )
    summary = offline.train(cfg, tmp_path / "run")
    assert summary["source"] == "minari" and summary["transitions"] == 100 and summary["episodes"] == 2
    assert summary["ref_origin"] == "metadata" and summary["ref_max_score"] == 5000.0
    mean_return = float(np.mean([e["rewards"].sum() for e in episodes]))
    b = base_level_for_return(mean_return, 6, 0.0003)
    assert 0 < b < 5
    evals = [json.loads(line) for line in (tmp_path / "run" / "evaluations.jsonl").read_text().splitlines()]
    assert [e["base_level"] for e in evals] == [b]  # the final evaluation does not move it
    assert dict(read_scalars(tmp_path / "run" / "logs")["train_base_level"])[10] == b
