"""The offline recipe end to end: short real runs of sota_scripts/atq_sac_offline.py on files made
here (HalfCheetah-v5 sizes), config errors, kill-and-resume, and sota_scripts/make_dataset.py."""
from __future__ import annotations

import importlib.util
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_atq.recipes.checkpoint import CheckpointError
from torchrl_atq.recipes.config import ConfigError
from torchrl_atq.recipes.readers import load_minari, read_d4rl_hdf5
from torchrl_atq.recipes.transitions import DatasetError
from torchrl_atq.recipes.logging import read_scalars

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ROOT / "conf")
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
    "network.num_cells=32", "network.depth=2", "dataset.num_qvalue_nets=3", "dataset.max_level=3",
    "optim.batch_size=32", "eval.episodes=1", "eval.final_episodes=2", "eval.max_steps=30",
    "logger.log_interval_updates=5", "progress_bar=false", "checkpoint.interval_updates=0",
]


@pytest.fixture(scope="module")
def cheetah_file(tmp_path_factory):
    """A small HalfCheetah-v5 file written the way make_dataset.py writes them (random policy)."""
    path = tmp_path_factory.mktemp("data") / "hc-random.hdf5"
    make_dataset.main(["random", "--env", "HalfCheetah-v5", "--steps", "1200", "--out", str(path), "--seed", "1",
                       "--num-envs", "1"])
    return path


def _cfg(*overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose(config_name="offline", overrides=list(overrides))


def test_configs_compose_with_paper_and_corl_settings():
    expected = {"halfcheetah_medium": (0.0000667, 10, "HalfCheetah-v5"),
                "halfcheetah_medium_replay": (0.0000667, 10, "HalfCheetah-v5"),
                "hopper_medium_replay": (0.0003, 200, "Hopper-v5"),
                "walker2d_medium_replay": (0.0003, 20, "Walker2d-v5")}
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
    assert params["dataset.fraction"] == "0.1,0.3,0.5" and params.estimator == "atq,sac"
    assert cfg.eval.final_episodes == 100


def test_config_errors_list_every_problem(tmp_path):
    cfg = _cfg("dataset.source=hdf5", "dataset.path=null", "dataset.fraction=0", "optim.num_updates=0",
               "scheduler.feed=never", "dataset.ref_min_score=1.0")
    with pytest.raises(ConfigError) as err:
        offline.run(cfg, tmp_path)
    msg = str(err.value)
    for part in ("dataset.path must name a D4RL-format .hdf5 file", "dataset.fraction must be a finite number > 0",
                 "optim.num_updates must be an integer >= 1", "scheduler.feed must be one of 'eval', 'dataset'",
                 "dataset.ref_min_score and dataset.ref_max_score must be set together"):
        assert part in msg
    with pytest.raises(ConfigError, match="dataset.source must be one of 'hdf5', 'minari', 'd4rl'"):
        offline.run(_cfg("dataset.source=csv"), tmp_path)


def test_wrong_env_for_dataset_is_a_clear_error(tmp_path, cheetah_file):
    cfg = _cfg("dataset=local_halfcheetah_medium", f"dataset.path={cheetah_file}", "dataset.env_name=Hopper-v5", *TINY)
    with pytest.raises(DatasetError, match=r"hc-random\.hdf5: field 'observations' has observation size 17 "
                                           r"but the environment of Hopper-v5 observes 11"):
        offline.run(cfg, tmp_path)


@pytest.mark.parametrize("estimator", ["atq", "sac"])
def test_short_offline_run(tmp_path, cheetah_file, estimator):
    cfg = _cfg("dataset=local_halfcheetah_medium", f"dataset.path={cheetah_file}", f"estimator={estimator}",
               "optim.num_updates=20", "eval.interval_updates=10", *TINY)
    summary = offline.run(cfg, tmp_path)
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

    def fake_evaluate(env, policy, num_episodes, max_steps):
        r = next(returns)
        return {"return": r, "return_std": 0.0, "length": 1.0, "returns": [r]}

    monkeypatch.setattr(offline, "evaluate", fake_evaluate)
    cfg = _cfg("dataset=local_halfcheetah_medium", f"dataset.path={cheetah_file}", "optim.num_updates=30",
               "eval.interval_updates=10", *TINY, "dataset.max_level=6", "dataset.beta=0.0001")
    offline.run(cfg, tmp_path)
    evals = [json.loads(line) for line in (tmp_path / "evaluations.jsonl").read_text().splitlines()]
    # b = min(5, floor(5 exp(-1e-4 R) + 1/2)): R=6000 -> 3, R=40000 -> 0, R=0 -> 5
    assert [e["base_level"] for e in evals] == [3, 0, 5]
    scalars = dict(read_scalars(tmp_path / "logs")["train_base_level"])
    assert scalars[10] == 5 and scalars[15] == 3 and scalars[25] == 0


def _script_cmd(run_dir, path, updates):
    return [sys.executable, str(ROOT / "sota_scripts" / "atq_sac_offline.py"), "dataset=local_halfcheetah_medium",
            *TINY, f"dataset.path={path}", f"optim.num_updates={updates}", "eval.interval_updates=50",
            "checkpoint.interval_updates=50", f"hydra.run.dir={run_dir}"]


def test_killed_run_resumes_to_the_same_end(tmp_path, cheetah_file):
    """SIGKILL after the first checkpoint, resume: ends at exactly num_updates with nothing logged
    twice, and the same networks as an uninterrupted run (RNG states, optimizers, counters)."""
    updates = 150
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    ref_dir, run_dir = tmp_path / "ref", tmp_path / "killed"
    proc = subprocess.Popen(_script_cmd(run_dir, cheetah_file, updates), env=env, cwd=tmp_path,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    latest = run_dir / "checkpoints" / "latest"  # written after the first complete checkpoint
    while not latest.exists() and proc.poll() is None:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    assert not (run_dir / "summary.json").exists()
    resumed = subprocess.Popen(_script_cmd(tmp_path / "unused", cheetah_file, updates) + [f"resume={run_dir}"],
                               env=env, cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    # meanwhile, the same run uninterrupted, in this process
    ref_dir.mkdir()
    offline.run(_cfg(*_script_cmd(ref_dir, cheetah_file, updates)[2:-1]), ref_dir)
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
    assert a["counters"] == b["counters"] == {"updates": updates}
    assert a["loss"].keys() == b["loss"].keys()
    for key in a["loss"]:
        if isinstance(a["loss"][key], torch.Tensor):
            assert torch.equal(a["loss"][key], b["loss"][key]), key
    # resuming a finished run, or with other settings, is refused with the reason
    overrides = _script_cmd(ref_dir, cheetah_file, updates)[2:-1] + [f"resume={ref_dir}"]
    with pytest.raises(CheckpointError, match="already >= optim.num_updates=150: the run is finished"):
        offline.run(_cfg(*overrides), ref_dir)
    with pytest.raises(CheckpointError, match="does not match this run: network.num_cells: checkpoint 32, this run 64"):
        offline.run(_cfg(*overrides, "network.num_cells=64", "optim.num_updates=300"), ref_dir)
    other = tmp_path / "other.hdf5"
    make_dataset.main(["random", "--env", "HalfCheetah-v5", "--steps", "1200", "--out", str(other), "--seed", "2",
                       "--num-envs", "1"])
    with pytest.raises(CheckpointError, match="dataset.fingerprint"):
        offline.run(_cfg(*overrides, f"dataset.path={other}", "optim.num_updates=300"), ref_dir)


# ------------------------------------------------------------------ make_dataset.py
def test_make_dataset_random_file_and_metadata(cheetah_file):
    ds = read_d4rl_hdf5(cheetah_file, expected_obs_dim=OBS, expected_action_dim=ACT)
    meta = ds.metadata
    assert meta["env_id"] == "HalfCheetah-v5" and meta["kind"] == "random"
    assert meta["ref_min_score"] == pytest.approx(-280.178953) and meta["ref_max_score"] == 12135.0
    with h5py.File(cheetah_file) as f:
        assert f["observations"].shape == (1200, OBS) and f["timeouts"][999] and f["timeouts"][-1]
        assert not f["terminals"][()].any()  # HalfCheetah never terminates
        assert meta["policy_return"] == pytest.approx(float(f["rewards"][:1000].sum()), rel=1e-5)


def test_make_dataset_medium_from_policy_snapshot_with_minari(tmp_path):
    from torchrl_atq.recipes.envs import env_specs, make_env
    from torchrl_atq.recipes.models import make_sac_models

    env = make_env("InvertedPendulum-v5")
    specs = env_specs(env)
    env.close()
    model = {"num_cells": 16, "depth": 1, "activation": "relu"}
    actor, _ = make_sac_models(specs["obs_dim"], specs["action_spec"], **model)
    snap = tmp_path / "policy.pt"
    torch.save({"format": make_dataset.POLICY_FORMAT, "env_id": "InvertedPendulum-v5", "model": model,
                "actor": actor.state_dict(), "eval_return": 12.0, "frames": 100}, snap)
    out = tmp_path / "ip-medium.hdf5"
    make_dataset.main(["medium", "--policy", str(snap), "--steps", "300", "--out", str(out), "--num-envs", "4",
                       "--ref-min-score", "0", "--ref-max-score", "1000",
                       "--minari-id", "local/ip/medium-v0", "--minari-root", str(tmp_path / "minari")])
    ds = read_d4rl_hdf5(out, terminate_on_end=True)
    assert ds.metadata["kind"] == "medium" and ds.metadata["policy_eval_return"] == 12.0
    assert ds.metadata["action_mode"] == "sampled"
    assert ds.metadata["ref_max_score"] == 1000.0 and len(ds) == 300 - 1  # d4rl drops the last row
    # InvertedPendulum terminates: the same episodes, rewards and terminations through Minari
    mds = load_minari("local/ip/medium-v0", root=str(tmp_path / "minari"))
    assert mds.metadata["env_id"] == "InvertedPendulum-v5" and mds.metadata["ref_max_score"] == 1000.0
    assert ds.data["next", "terminated"].any()
    assert len(mds) == len(ds) + 1  # Minari keeps the last row, d4rl's qlearning_dataset does not
    assert torch.equal(mds.data["next", "terminated"][:-1], ds.data["next", "terminated"])
    assert torch.equal(mds.data["next", "reward"][:-1], ds.data["next", "reward"])
    assert torch.equal(mds.data["episode"][:-1], ds.data["episode"])
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        make_dataset.main(["medium", "--policy", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "x.hdf5")])


def test_make_dataset_medium_replay_from_a_replay_buffer(tmp_path):
    from tensordict import TensorDict

    n = 50
    term = torch.zeros(n, 1, dtype=torch.bool)
    term[19] = True
    trunc = torch.zeros(n, 1, dtype=torch.bool)
    trunc[39] = True
    td = TensorDict({"observation": torch.randn(n, 4), "action": torch.rand(n, 1),
                     "next": {"observation": torch.randn(n, 4), "reward": torch.randn(n, 1), "terminated": term,
                              "truncated": trunc, "done": term | trunc}}, [n])
    td.memmap(tmp_path / "replay")
    (tmp_path / "run.json").write_text(json.dumps({"env_id": "InvertedPendulum-v5", "final_eval_return": 7.0,
                                                   "frames": n}))
    out = tmp_path / "mr.hdf5"
    make_dataset.main(["medium-replay", "--buffer", str(tmp_path / "replay"), "--out", str(out),
                       "--ref-min-score", "0", "--ref-max-score", "1000"])
    ds = read_d4rl_hdf5(out)
    # row 39 (time limit) and row 49 (the buffer's cut) are timeouts: skipped as d4rl does
    assert len(ds) == n - 2 and ds.metadata["env_id"] == "InvertedPendulum-v5"
    keep = np.ones(n, bool)
    keep[[39, 49]] = False
    np.testing.assert_array_equal(ds.data["next", "reward"].numpy(), td["next", "reward"].numpy()[keep])
    np.testing.assert_array_equal(ds.data["next", "observation"].numpy(), td["next", "observation"].numpy()[keep])
    assert ds.data["next", "terminated"].squeeze(-1).nonzero().squeeze(-1).tolist() == [19]
    assert ds.metadata["num_episodes"] == 3 and ds.metadata["policy_eval_return"] == 7.0


def test_make_dataset_reads_a_recipe_checkpoint(tmp_path):
    """--policy may be a checkpoint directory of the online/offline recipes (Checkpointer layout)."""
    from torchrl_atq.recipes.checkpoint import Checkpointer
    from torchrl_atq.recipes.envs import env_specs, make_env
    from torchrl_atq.recipes.models import make_atq_loss, make_sac_models

    env = make_env("InvertedPendulum-v5")
    specs = env_specs(env)
    env.close()
    actor, qvalue = make_sac_models(specs["obs_dim"], specs["action_spec"], num_cells=16, depth=1)
    loss = make_atq_loss(actor, qvalue, estimator="sac")
    meta = {"env.name": "InvertedPendulum-v5", "network.num_cells": 16, "network.depth": 1,
            "network.activation": "relu"}
    Checkpointer(tmp_path / "run" / "checkpoints", metadata=meta).save(
        500, {"loss": loss}, counters={"frames": 500, "best_eval": 42.0})
    loaded, info = make_dataset.load_policy(tmp_path / "run")
    assert info["env_id"] == "InvertedPendulum-v5" and info["frames"] == 500 and info["eval_return"] == 42.0
    for (k, v), (k2, v2) in zip(actor.state_dict().items(), loaded.state_dict().items()):
        assert k == k2 and torch.equal(v, v2)
    with pytest.raises(ValueError, match="do not fit"):
        make_dataset.load_policy(tmp_path / "run", env_id="HalfCheetah-v5")


def test_load_buffer_rows_from_a_wrapped_replay_buffer_dump(tmp_path):
    """A recipe checkpoint's replay_buffer/ (ReplayBuffer.dumps): filled length, oldest row first."""
    from tensordict import TensorDict
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    def rows(start, n):
        i = torch.arange(start, start + n, dtype=torch.float32)[:, None]
        return TensorDict({"observation": i, "action": i, "next": {
            "observation": i + 1, "reward": i, "terminated": torch.zeros(n, 1, dtype=torch.bool),
            "truncated": torch.zeros(n, 1, dtype=torch.bool), "done": torch.zeros(n, 1, dtype=torch.bool)}}, [n])

    part = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=4)
    part.extend(rows(0, 30))
    part.dumps(tmp_path / "part")
    out = make_dataset.load_buffer_rows(tmp_path / "part")
    assert out["rewards"].tolist() == list(range(30)) and out["timeouts"][-1]
    wrapped = TensorDictReplayBuffer(storage=LazyTensorStorage(20), batch_size=4)
    wrapped.extend(rows(0, 30))
    wrapped.dumps(tmp_path / "wrapped")
    out = make_dataset.load_buffer_rows(tmp_path / "wrapped")
    assert out["rewards"].tolist() == list(range(10, 30))
    np.testing.assert_array_equal(out["next_observations"][:, 0], np.arange(11, 31))


def test_collect_episodes_with_several_envs_returns_whole_episodes():
    def act(obs):  # a deterministic policy: the batch must not change what one env does
        return np.clip(obs[:, :1] * 2.0, -3, 3)

    one = make_dataset.collect_episodes("InvertedPendulum-v5", 150, seed=5, act_fn=act, num_envs=1)
    three = make_dataset.collect_episodes("InvertedPendulum-v5", 150, seed=5, act_fn=act, num_envs=3)
    assert sum(len(e["rewards"]) for e in three) == 150
    for e in three:
        assert len(e["observations"]) == len(e["actions"]) + 1
        assert e["terminations"][-1] or e["truncations"][-1]
        assert not (e["terminations"][:-1].any() or e["truncations"][:-1].any())
    assert sum(e["cut"] for e in three) <= 3 and not any(e["cut"] for e in three[:-3])
    # env 0 of the three is seeded like the single env: its first episode is the same
    first_env0 = next(e for e in three if np.allclose(e["observations"][0], one[0]["observations"][0]))
    if not one[0]["cut"] and not first_env0["cut"]:
        np.testing.assert_array_equal(first_env0["actions"], one[0]["actions"])


def test_sigterm_saves_a_checkpoint_and_the_run_resumes(tmp_path, cheetah_file, monkeypatch):
    real_evaluate = offline.evaluate
    calls = []

    def evaluate_then_sigterm(*args, **kwargs):
        calls.append(1)
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGTERM)  # as a cluster scheduler would, mid-run
        return real_evaluate(*args, **kwargs)

    monkeypatch.setattr(offline, "evaluate", evaluate_then_sigterm)
    overrides = ["dataset=local_halfcheetah_medium", *TINY, f"dataset.path={cheetah_file}", "optim.num_updates=40",
                 "eval.interval_updates=10"]
    out = offline.run(_cfg(*overrides), tmp_path)
    assert out == {"interrupted": "SIGTERM", "updates": 10}
    assert (tmp_path / "checkpoints" / "step_000000000010" / "manifest.json").is_file()
    summary = offline.run(_cfg(*overrides, f"resume={tmp_path}"), tmp_path)
    assert summary["updates"] == 40
    evals = [json.loads(line) for line in (tmp_path / "evaluations.jsonl").read_text().splitlines()]
    assert [e["updates"] for e in evals] == [10, 20, 30, 40]


def test_minari_source_run_with_base_level_fed_by_the_dataset(tmp_path):
    """dataset.source=minari end to end, and scheduler.feed=dataset (eq. 11 on the data's mean return)."""
    pytest.importorskip("minari")
    from torchrl_atq import base_level_for_return
    from torchrl_atq.recipes.writers import write_minari

    rng = np.random.default_rng(0)
    episodes = []
    for t in (40, 60):
        episodes.append({"observations": rng.normal(size=(t + 1, OBS)), "actions": rng.uniform(-1, 1, (t, ACT)),
                         "rewards": rng.normal(50.0, 1.0, size=t), "terminations": np.zeros(t, bool),
                         "truncations": np.r_[np.zeros(t - 1, bool), [True]]})
    write_minari("local/halfcheetah/tiny-v0", episodes, env_id="HalfCheetah-v5", ref_min_score=0.0,
                 ref_max_score=5000.0, root=tmp_path / "store")
    cfg = _cfg("dataset=minari_halfcheetah_medium", *TINY, "dataset.dataset_id=local/halfcheetah/tiny-v0",
               f"dataset.root={tmp_path / 'store'}", "scheduler.feed=dataset", "eval.interval_updates=0",
               "optim.num_updates=10", "dataset.max_level=6", "dataset.beta=0.0003")
    summary = offline.run(cfg, tmp_path / "run")
    assert summary["source"] == "minari" and summary["transitions"] == 100 and summary["episodes"] == 2
    assert summary["ref_origin"] == "metadata" and summary["ref_max_score"] == 5000.0
    mean_return = float(np.mean([e["rewards"].sum() for e in episodes]))
    b = base_level_for_return(mean_return, 6, 0.0003)
    assert 0 < b < 5
    evals = [json.loads(line) for line in (tmp_path / "run" / "evaluations.jsonl").read_text().splitlines()]
    assert [e["base_level"] for e in evals] == [b]  # the final evaluation does not move it
    assert dict(read_scalars(tmp_path / "run" / "logs")["train_base_level"])[10] == b
