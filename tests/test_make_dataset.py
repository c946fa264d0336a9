"""sota_scripts/make_dataset.py: random / medium / medium-replay files from short real runs, the
policies and replay buffers of a real online-recipe run (tests/online_run.py), and Minari copies."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_atq.recipes.data.readers import load_minari, read_d4rl_hdf5
from torchrl_atq.recipes.data.rollouts import collect_episodes, load_buffer_rows
from torchrl_atq.recipes.run.checkpoint import CheckpointError
from torchrl_atq.recipes.trained_models import load_actor, read_recipe_checkpoint

ROOT = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


def _load_script():
    spec = importlib.util.spec_from_file_location("make_dataset", ROOT / "sota_scripts" / "make_dataset.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


make_dataset = _load_script()


def test_random_file_and_metadata(tmp_path):
    path = tmp_path / "hc-random.hdf5"
    make_dataset.main(
        ["random", "--env", "HalfCheetah-v5", "--steps", "1200", "--out", str(path), "--seed", "1", "--num-envs", "1"]
    )
    ds = read_d4rl_hdf5(path, expected_obs_dim=17, expected_action_dim=6)
    meta = ds.metadata
    assert meta["env_id"] == "HalfCheetah-v5" and meta["kind"] == "random"
    assert meta["ref_min_score"] == pytest.approx(-280.178953) and meta["ref_max_score"] == 12135.0
    with h5py.File(path) as f:
        assert f["observations"].shape == (1200, 17) and f["timeouts"][999] and f["timeouts"][-1]
        assert not f["terminals"][()].any()  # HalfCheetah never terminates
        assert meta["policy_return"] == pytest.approx(float(f["rewards"][:1000].sum()), rel=1e-5)
    assert len(ds) == 1200 - 2  # rows 999 (time limit) and 1199 (the cut, and the last row) dropped


def _rows(path):
    with h5py.File(path) as f:
        return {k: f[k][()] for k in ("observations", "actions", "rewards", "terminals", "timeouts")}


def test_medium_rolls_out_the_online_recipes_policy(online_sac_run, tmp_path):
    """--policy <run dir>: the latest checkpoint's actor, rebuilt by recipes.trained_models.load_actor."""
    out = tmp_path / "ip-medium.hdf5"
    make_dataset.main(
        [
            "medium",
            "--policy",
            str(online_sac_run),
            "--steps",
            "300",
            "--out",
            str(out),
            "--num-envs",
            "4",
            "--ref-min-score",
            "0",
            "--ref-max-score",
            "1000",
            "--minari-id",
            "local/ip/medium-v0",
            "--minari-root",
            str(tmp_path / "minari"),
        ]
    )
    counters = read_recipe_checkpoint(online_sac_run).counters
    ds = read_d4rl_hdf5(out, terminate_on_end=True)
    meta = ds.metadata
    assert meta["kind"] == "medium" and meta["env_id"] == "InvertedPendulum-v5" and meta["action_mode"] == "sampled"
    assert meta["policy_frames"] == 300 and meta["policy"].endswith("step_000000000300")
    assert meta["policy_best_eval_return"] == counters["best_eval"] is not None
    assert meta["ref_max_score"] == 1000.0 and len(ds) == 300 - 1  # d4rl drops the last row
    # InvertedPendulum terminates: the same episodes, rewards and terminations through Minari
    mds = load_minari("local/ip/medium-v0", root=str(tmp_path / "minari"))
    assert mds.metadata["env_id"] == "InvertedPendulum-v5" and mds.metadata["ref_max_score"] == 1000.0
    assert ds.data["next", "terminated"].any() and len(mds) == len(ds) + 1  # Minari keeps the last row
    assert torch.equal(mds.data["next", "terminated"][:-1], ds.data["next", "terminated"])
    assert torch.equal(mds.data["next", "reward"][:-1], ds.data["next", "reward"])
    assert torch.equal(mds.data["episode"][:-1], ds.data["episode"])


def test_medium_deterministic_actions_are_the_checkpoints(online_sac_run, tmp_path):
    """The file's actions are tanh(loc) of the chosen checkpoint's actor; an earlier checkpoint
    (checkpoints/step_N: a weaker policy) gives other actions."""
    rows = {}
    for step in (100, 300):
        ckpt = online_sac_run / "checkpoints" / f"step_{step:012d}"
        out = tmp_path / f"det{step}.hdf5"
        make_dataset.main(
            [
                "medium",
                "--policy",
                str(ckpt),
                "--steps",
                "60",
                "--out",
                str(out),
                "--num-envs",
                "2",
                "--deterministic",
                "--env",
                "InvertedPendulum-v5",
            ]
        )
        rows[step] = _rows(out)
        actor, info = load_actor(ckpt)
        assert info.step == step
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            obs = torch.as_tensor(rows[step]["observations"])
            expected = actor(TensorDict({"observation": obs}, [obs.shape[0]]))["action"].numpy()
        np.testing.assert_allclose(rows[step]["actions"], expected, rtol=1e-5, atol=1e-6)
    n = min(len(rows[100]["actions"]), len(rows[300]["actions"]))
    assert not np.allclose(rows[100]["actions"][:n], rows[300]["actions"][:n])
    with pytest.raises(SystemExit, match="was trained on InvertedPendulum-v5"):
        make_dataset.main(
            ["medium", "--policy", str(online_sac_run), "--env", "Hopper-v5", "--out", str(tmp_path / "x.hdf5")]
        )
    with pytest.raises(CheckpointError, match="missing_run.*does not exist"):
        make_dataset.main(["medium", "--policy", str(tmp_path / "missing_run"), "--out", str(tmp_path / "x.hdf5")])


def test_medium_replay_from_the_online_run(online_sac_run, tmp_path):
    """--buffer <run dir>: the latest checkpoint's replay_buffer/, its env from the checkpoint."""
    out = tmp_path / "ip-medium-replay.hdf5"
    make_dataset.main(["medium-replay", "--buffer", str(online_sac_run), "--out", str(out)])
    counters = read_recipe_checkpoint(online_sac_run).counters
    rows = _rows(out)
    meta = read_d4rl_hdf5(out).metadata
    assert meta["env_id"] == "InvertedPendulum-v5" and meta["kind"] == "medium-replay"
    assert meta["policy_frames"] == 300 and meta["buffer"].endswith("step_000000000300/replay_buffer")
    assert len(rows["rewards"]) == counters["frames"] == 300  # the buffer holds every frame
    # every episode the run finished ends in a terminal or a time-limit row; the last row is the cut
    assert int(rows["terminals"].sum() + rows["timeouts"][:-1].sum()) == counters["episodes"] > 0
    assert rows["timeouts"][-1] != rows["terminals"][-1]
    again = tmp_path / "again.hdf5"
    make_dataset.main(
        [
            "medium-replay",
            "--buffer",
            str(online_sac_run / "checkpoints" / "step_000000000300" / "replay_buffer"),
            "--out",
            str(again),
        ]
    )
    np.testing.assert_array_equal(_rows(again)["rewards"], rows["rewards"])


def test_medium_replay_from_a_memmap_buffer_needs_env(tmp_path):
    n = 50
    term = torch.zeros(n, 1, dtype=torch.bool)
    term[19] = True
    trunc = torch.zeros(n, 1, dtype=torch.bool)
    trunc[39] = True
    td = TensorDict(
        {
            "observation": torch.randn(n, 4),
            "action": torch.rand(n, 1),
            "next": {
                "observation": torch.randn(n, 4),
                "reward": torch.randn(n, 1),
                "terminated": term,
                "truncated": trunc,
                "done": term | trunc,
            },
        },
        [n],
    )
    td.memmap(tmp_path / "replay")
    out = tmp_path / "mr.hdf5"
    with pytest.raises(SystemExit, match="medium-replay needs --env"):
        make_dataset.main(["medium-replay", "--buffer", str(tmp_path / "replay"), "--out", str(out)])
    make_dataset.main(
        [
            "medium-replay",
            "--buffer",
            str(tmp_path / "replay"),
            "--out",
            str(out),
            "--env",
            "InvertedPendulum-v5",
            "--ref-min-score",
            "0",
            "--ref-max-score",
            "1000",
        ]
    )
    ds = read_d4rl_hdf5(out)
    # row 39 (time limit) and row 49 (the buffer's cut, and the last row) are skipped as d4rl does
    assert len(ds) == n - 2 and ds.metadata["env_id"] == "InvertedPendulum-v5"
    keep = np.ones(n, bool)
    keep[[39, 49]] = False
    np.testing.assert_array_equal(ds.data["next", "reward"].numpy(), td["next", "reward"].numpy()[keep])
    np.testing.assert_array_equal(ds.data["next", "observation"].numpy(), td["next", "observation"].numpy()[keep])
    assert ds.data["next", "terminated"].squeeze(-1).nonzero().squeeze(-1).tolist() == [19]
    assert ds.metadata["num_episodes"] == 3


def test_load_buffer_rows_from_a_wrapped_replay_buffer_dump(tmp_path):
    """A recipe checkpoint's replay_buffer/ (ReplayBuffer.dumps): filled length, oldest row first."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    def rows(start, n):
        i = torch.arange(start, start + n, dtype=torch.float32)[:, None]
        return TensorDict(
            {
                "observation": i,
                "action": i,
                "next": {
                    "observation": i + 1,
                    "reward": i,
                    "terminated": torch.zeros(n, 1, dtype=torch.bool),
                    "truncated": torch.zeros(n, 1, dtype=torch.bool),
                    "done": torch.zeros(n, 1, dtype=torch.bool),
                },
            },
            [n],
        )

    part = TensorDictReplayBuffer(storage=LazyTensorStorage(100), batch_size=4)
    part.extend(rows(0, 30))
    part.dumps(tmp_path / "part")
    out = load_buffer_rows(tmp_path / "part")
    assert out["rewards"].tolist() == list(range(30)) and out["timeouts"][-1]
    wrapped = TensorDictReplayBuffer(storage=LazyTensorStorage(20), batch_size=4)
    wrapped.extend(rows(0, 30))
    wrapped.dumps(tmp_path / "wrapped")
    out = load_buffer_rows(tmp_path / "wrapped")
    assert out["rewards"].tolist() == list(range(10, 30))
    np.testing.assert_array_equal(out["next_observations"][:, 0], np.arange(11, 31))
    with pytest.raises(FileNotFoundError, match="expected a directory"):
        load_buffer_rows(tmp_path / "buffer.pt")


def test_collect_episodes_with_several_envs_returns_whole_episodes():
    def act(obs):  # a deterministic policy: the batch must not change what one env does
        return np.clip(obs[:, :1] * 2.0, -3, 3)

    one = collect_episodes("InvertedPendulum-v5", 150, seed=5, act_fn=act, num_envs=1)
    three = collect_episodes("InvertedPendulum-v5", 150, seed=5, act_fn=act, num_envs=3)
    assert sum(len(e["rewards"]) for e in three) == 150
    for e in three:
        assert len(e["observations"]) == len(e["actions"]) + 1
        assert e["terminations"][-1] or e["truncations"][-1]
        assert not (e["terminations"][:-1].any() or e["truncations"][:-1].any())
    assert sum(e["cut"] for e in three) <= 3 and not any(e["cut"] for e in three[:-3])
    # env 0 of the three is seeded like the single env: its first two episodes (both ended within the 50 or so
    # steps env 0 gets, at this seed) are the single env's first two, step for step
    for ref in one[:2]:
        same_start = [e for e in three if np.array_equal(e["observations"][0], ref["observations"][0])]
        assert len(same_start) == 1 and not same_start[0]["cut"] and not ref["cut"]
        for key in ("observations", "actions", "rewards", "terminations", "truncations"):
            np.testing.assert_array_equal(same_start[0][key], ref[key], err_msg=key)


def test_train_mode_points_to_the_online_recipe():
    with pytest.raises(SystemExit, match=r"train was removed: train the behaviour policy with the online recipe"):
        make_dataset.main(["train", "--env", "HalfCheetah-v5", "--out", "unused"])
