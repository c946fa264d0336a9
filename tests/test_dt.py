"""algo=dt, the Decision Transformer of the offline recipe: its trajectory segments against a hand
computation (returns-to-go, padding and masks at episode starts), its evaluation context (reset at each
episode start, capped at the context length, driven by GymnasiumEvalEnv), the refusals (a dataset without
episode boundaries, estimator=atq), and a short real run on a D4RL-format file that writes its records,
resumes exactly and evaluates the same from its checkpoint."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from conf_dirs import OFFLINE_CONF
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from torchrl_atq.recipes.algorithms import ALGORITHMS
from torchrl_atq.recipes.algorithms.dt import DTEvalPolicy, SegmentSampler, check_episodes, target_return
from torchrl_atq.recipes.config import ConfigError
from torchrl_atq.recipes.data.transitions import DatasetError, OfflineDataset, make_transitions
from torchrl_atq.recipes.run.logging import read_scalars
from torchrl_atq.recipes.trained_models import load_policy
from torchrl_atq.recipes.training.evaluation import GymnasiumEvalEnv, evaluate

pytest.importorskip("transformers")

ROOT = Path(__file__).resolve().parents[1]
OBS, ACT = 17, 6  # HalfCheetah-v5's sizes
RECORDS = ("config.yaml", "checkpoints", "logs", "evaluations.jsonl", "summary.json")

_spec = importlib.util.spec_from_file_location("atq_sac_offline_dt", ROOT / "sota_scripts" / "atq_sac_offline.py")
offline = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(offline)

TINY = [
    "algo=dt",
    "dataset=local_halfcheetah_medium",
    "dataset.ref_min_score=0.0",
    "dataset.ref_max_score=100.0",
    "algo.n_embd=16",
    "algo.n_layer=1",
    "algo.n_inner=32",
    "algo.lr=1e-3",
    "algo.warmup_steps=40",  # the resume at 30 updates lands inside the warm-up
    "algo.batch_size=16",
    "optim.batch_size=256",  # not DT's: a preset's batch leaves DT's as it is
    "eval.episodes=1",
    "eval.final_episodes=1",
    "eval.max_steps=25",
    "eval.interval_updates=30",
    "logger.log_interval_updates=10",
    "checkpoint.interval_updates=0",
    "progress_bar=false",
]


def _cfg(*overrides):
    with initialize_config_dir(config_dir=str(OFFLINE_CONF), version_base="1.3"):
        return compose("offline", overrides=[*TINY, *overrides])


def _dataset(rewards, episode) -> OfflineDataset:
    n = len(rewards)
    obs = torch.arange(n, dtype=torch.float32).unsqueeze(-1) + 1.0  # row i observes i + 1 (0 is padding)
    act = -obs
    td = make_transitions(obs, act, torch.tensor(rewards), obs, torch.zeros(n), torch.zeros(n), torch.tensor(episode))
    return OfflineDataset(td, "hdf5", "tiny.hdf5")


def _write(path: Path, rows: int, *, timeouts_every: int | None = 100, terminals: bool = False) -> Path:
    rng = np.random.default_rng(0)
    fields = {
        "observations": rng.normal(size=(rows, OBS)).astype(np.float32),
        "actions": rng.uniform(-0.9, 0.9, size=(rows, ACT)).astype(np.float32),
        "rewards": rng.normal(size=rows).astype(np.float32),
        "terminals": np.full(rows, terminals, bool),
    }
    if timeouts_every is not None:
        fields["timeouts"] = np.zeros(rows, bool)
        fields["timeouts"][timeouts_every - 1 :: timeouts_every] = True
    with h5py.File(path, "w") as f:
        for key, value in fields.items():
            f[key] = value
        f["metadata/env_id"] = "HalfCheetah-v5"
    return path


# ----------------------------------------------------------------------------- segments
def test_segments_match_a_hand_computation():
    """Episodes of 3 and 4 steps, rewards 1..7, context 3, reward scale 0.5."""
    ds = _dataset([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0], [4, 4, 4, 9, 9, 9, 9])
    sampler = SegmentSampler(ds, context=3, batch_size=4, reward_scale=0.5, seed=0)
    seg = sampler.segments(torch.tensor([0, 2, 3, 6]))
    # returns-to-go: 6, 5, 3 | 22, 18, 13, 7 (halved); the steps before an episode's start are padding
    assert seg["return_to_go"].squeeze(-1).tolist() == [
        [0.0, 0.0, 3.0],
        [3.0, 2.5, 1.5],
        [0.0, 0.0, 11.0],
        [9.0, 6.5, 3.5],
    ]
    assert seg["mask"].tolist() == [[False, False, True], [True, True, True], [False, False, True], [True, True, True]]
    assert seg["observation"].squeeze(-1).tolist() == [[0, 0, 1], [1, 2, 3], [0, 0, 4], [5, 6, 7]]
    assert seg["action"].squeeze(-1).tolist() == [[0, 0, -1], [-1, -2, -3], [0, 0, -4], [-5, -6, -7]]
    assert seg.batch_size == torch.Size([4, 3])


def test_sampler_is_seeded_uniform_and_resumes_exactly():
    ds = _dataset([1.0] * 7, [0, 0, 0, 1, 1, 1, 1])
    a = SegmentSampler(ds, context=3, batch_size=5, reward_scale=1.0, seed=3)
    b = SegmentSampler(ds, context=3, batch_size=5, reward_scale=1.0, seed=3)
    for _ in range(3):
        assert torch.equal(a.sample()["observation"], b.sample()["observation"])
    state = a.state_dict()
    expected = [a.sample()["observation"] for _ in range(2)]
    c = SegmentSampler(ds, context=3, batch_size=5, reward_scale=1.0, seed=99)
    c.load_state_dict(state)
    assert all(torch.equal(c.sample()["observation"], e) for e in expected)
    # every row is a segment's end equally often: the last step of 7000 segments
    ends = SegmentSampler(ds, context=3, batch_size=7000, reward_scale=1.0, seed=0).sample()["observation"][:, -1]
    counts = torch.bincount(ends.squeeze(-1).long(), minlength=8)[1:]
    assert counts.min() > 850 and counts.max() < 1150, counts


# ----------------------------------------------------------------------------- evaluation context
class _Recorder(torch.nn.Module):
    """A stand-in actor: records its inputs, acts with the sum of the context's last observation."""

    def __init__(self):
        super().__init__()
        self.inputs = []

    def forward(self, td):
        self.inputs.append(td.clone())
        obs = td["observation"]
        return td.set("action", obs[..., :1].expand(*obs.shape[:-1], 2) * 0.01)


def test_eval_context_resets_at_episode_start_and_keeps_the_last_20_steps():
    actor = _Recorder()
    policy = DTEvalPolicy(actor, context=20, target=100.0, reward_scale=0.1, obs_dim=3, action_dim=2)
    policy.start_episode(0)
    for t in range(25):
        policy(TensorDict({"observation": torch.full((3,), float(t + 1)), "env_index": torch.tensor(0)}))
        policy.observe_reward(0, 2.0)
    first, last = actor.inputs[0], actor.inputs[-1]
    assert first["observation"].shape == (1, 20, 3)  # one row, the context length
    assert first["observation"][0, :, 0].tolist() == [0.0] * 19 + [1.0]  # padding before the first step
    assert first["return_to_go"][0, -1, 0].item() == pytest.approx(10.0)  # the target x the scale
    # after 25 steps: steps 6..25, the return-to-go down by 2 per reward received
    assert last["observation"][0, :, 0].tolist() == [float(t) for t in range(6, 26)]
    assert last["return_to_go"][0, :, 0].tolist() == pytest.approx([(100.0 - 2.0 * t) * 0.1 for t in range(5, 25)])
    assert last["action"][0, :-1, 0].tolist() == pytest.approx([0.01 * t for t in range(6, 25)])  # its own actions
    assert last["action"][0, -1].tolist() == [0.0, 0.0]  # the step's own action is not known yet
    policy.start_episode(0)  # a new episode: an empty context and the target again
    policy(TensorDict({"observation": torch.full((3,), 7.0), "env_index": torch.tensor(0)}))
    assert actor.inputs[-1]["observation"][0, :, 0].tolist() == [0.0] * 19 + [7.0]
    assert actor.inputs[-1]["return_to_go"][0, :, 0].tolist() == pytest.approx([0.0] * 19 + [10.0])


class _Episodic:
    """An episodic policy that logs what GymnasiumEvalEnv calls."""

    def __init__(self):
        self.log = []

    def start_episode(self, index):
        self.log.append(("start", index))

    def observe_reward(self, index, reward):
        self.log.append(("reward", index))

    def __call__(self, td):
        self.log.append(("act", td["env_index"].tolist()))
        return td.set("action", torch.zeros(*td.batch_size, ACT))


@pytest.mark.parametrize("num_envs", [1, 2])
def test_gymnasium_eval_env_drives_an_episodic_policy(num_envs):
    env = GymnasiumEvalEnv("HalfCheetah-v5", seed=0, max_episode_steps=3, num_envs=num_envs)
    policy = _Episodic()
    out = evaluate(env, policy, num_episodes=3, max_steps=3)
    env.close()
    assert out["lengths"] == [3, 3, 3]
    starts = [e for e in policy.log if e[0] == "start"]
    assert len(starts) == 3 and sum(e[0] == "reward" for e in policy.log) == 9
    if num_envs == 1:  # one episode after another, each begun by a start
        assert policy.log[:4] == [("start", 0), ("act", 0), ("reward", 0), ("act", 0)]
    else:  # copies 0 and 1 side by side, then copy 0's second episode alone
        assert policy.log[:5] == [("start", 0), ("start", 1), ("act", [0, 1]), ("reward", 0), ("reward", 1)]
        assert ("start", 0) in policy.log[5:] and policy.log[-2] == ("act", [0])


def _tiny_dt_policy():
    from torchrl.data import Bounded

    from torchrl_atq.recipes.algorithms.dt import make_models

    settings = {"n_embd": 8, "n_layer": 1, "n_head": 1, "n_inner": 16, "activation": "relu", "n_positions": 64}
    torch.manual_seed(0)
    spec = Bounded(-torch.ones(ACT), torch.ones(ACT), (ACT,))
    actor, _ = make_models({**settings, "dropout": 0.1}, OBS, spec, None, "cpu")
    return DTEvalPolicy(actor, context=20, target=50.0, reward_scale=0.01, obs_dim=OBS, action_dim=ACT)


def test_side_by_side_copies_keep_their_own_context_and_episodes_are_deterministic():
    """Copy 0's first episode of a 2-copy evaluation is the 1-copy evaluation's first episode (same seed):
    the other copy's steps never enter its context; dropout is off, so the same episode repeats exactly."""
    policy = _tiny_dt_policy()
    one = GymnasiumEvalEnv("HalfCheetah-v5", seed=5, max_episode_steps=30)
    alone = evaluate(one, policy, num_episodes=2, max_steps=30)["returns"]
    one.set_seed(5)
    assert evaluate(one, policy, num_episodes=2, max_steps=30)["returns"] == alone
    one.close()
    two = GymnasiumEvalEnv("HalfCheetah-v5", seed=5, max_episode_steps=30, num_envs=2)
    side_by_side = evaluate(two, policy, num_episodes=3, max_steps=30)["returns"]
    two.close()
    assert side_by_side[0] == alone[0] and side_by_side[1] != alone[1]
    with pytest.raises(TypeError, match="keeps a state per episode"):  # a TorchRL rollout cannot drive it
        from torchrl_atq.recipes.training.envs import make_env

        evaluate(make_env("HalfCheetah-v5"), policy, num_episodes=1, max_steps=3)


# ----------------------------------------------------------------------------- refusals
def test_a_dataset_without_episode_boundaries_is_refused_before_anything_is_written(tmp_path):
    no_ends = _write(tmp_path / "no_ends.hdf5", 1500, timeouts_every=None)  # one 1499-step episode
    with pytest.raises(DatasetError) as err:
        offline.train(_cfg(f"dataset.path={no_ends}", "optim.num_updates=2"), tmp_path / "run")
    msg = str(err.value)
    assert "no_ends.hdf5: algo=dt needs the episodes' boundaries" in msg
    assert "an episode of 1499 transitions" in msg and "time limit of 1000 steps" in msg
    assert "'timeouts' and 'terminals'" in msg and "algo=sac_n, cql, iql" in msg
    # each row its own episode
    every_row = _write(tmp_path / "every_row.hdf5", 300, timeouts_every=None, terminals=True)
    with pytest.raises(DatasetError, match=r"every one of its 299 transitions is an episode of its own"):
        offline.train(_cfg(f"dataset.path={every_row}", "optim.num_updates=2"), tmp_path / "run")
    assert not [name for name in RECORDS if (tmp_path / "run" / name).exists()]
    # the same sizes with their episode ends read fine
    ends = torch.tensor([0, 0, 1, 1])
    two = make_transitions(*[torch.zeros(4, 1)] * 2, torch.zeros(4), torch.zeros(4, 1), *[torch.zeros(4)] * 2, ends)
    check_episodes(OfflineDataset(two, "hdf5", "ok"), max_episode_steps=2)


def test_a_missing_transformers_package_is_refused_with_the_extra(tmp_path, monkeypatch):
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "transformers" else real_find_spec(name, *a)
    )
    with pytest.raises(ConfigError, match=r'algo=dt needs the transformers package .* pip install -e "\.\[dt\]"'):
        offline.train(_cfg(), tmp_path / "run")
    assert not [name for name in RECORDS if (tmp_path / "run" / name).exists()]


def test_estimator_atq_and_bad_settings_are_refused(tmp_path):
    with pytest.raises(ConfigError) as err:
        offline.train(_cfg("estimator=atq", "algo.n_head=3", "algo.context=400"), tmp_path / "run")
    msg = str(err.value)
    assert "algo=dt trains its own actor term (Decision Transformer" in msg and "must be 'sac'" in msg
    assert "algo.n_embd (16) must be a multiple of algo.n_head (3)" in msg
    assert "algo.n_positions (1024) must be at least 3 x algo.context (1200)" in msg
    assert not [name for name in RECORDS if (tmp_path / "run" / name).exists()]
    assert not ALGORITHMS["dt"].accepts_estimator


# ----------------------------------------------------------------------------- a real run
def test_dt_trains_resumes_exactly_and_its_checkpoint_evaluates_the_same(tmp_path):
    data = _write(tmp_path / "hc.hdf5", 600)  # 6 episodes of 99 kept rows (timeouts and the last row dropped)
    cfg = _cfg(f"dataset.path={data}", "optim.num_updates=60")
    straight = offline.train(cfg, tmp_path / "straight")
    assert straight["finished"] and straight["updates"] == 60 and straight["algo"] == "dt"
    assert all((tmp_path / "straight" / name).exists() for name in RECORDS)
    assert np.isfinite(straight["final_return"]) and straight["final_episodes"] == 1
    loss = [v for _, v in read_scalars(tmp_path / "straight" / "logs")["train_loss"]]
    assert len(loss) == 6 and loss[-1] < loss[0], loss  # the L2 to the dataset's actions falls
    state = torch.load(tmp_path / "straight" / "checkpoints" / "step_000000000060" / "state.pt", weights_only=True)
    best = max(float(r) for r in _episode_returns(data))
    assert float(state["loss"]["target_return"]) == pytest.approx(best + 0.2 * abs(best))  # 1.2 x the best
    assert "batches" in state  # the segment sampler's generator
    # 30 updates, then a resume to 60: the same evaluations and networks as the straight run
    offline.train(_cfg(f"dataset.path={data}", "optim.num_updates=30"), tmp_path / "resumed")
    resume = f"resume={tmp_path / 'resumed'}"
    resumed = offline.train(_cfg(f"dataset.path={data}", "optim.num_updates=60", resume), tmp_path)
    assert resumed["updates"] == 60 and resumed["final_return"] == straight["final_return"]

    def evals(run):
        return [json.loads(line) for line in (run / "evaluations.jsonl").read_text().splitlines()]

    assert evals(tmp_path / "resumed") == evals(tmp_path / "straight")
    other = torch.load(tmp_path / "resumed" / "checkpoints" / "step_000000000060" / "state.pt", weights_only=True)
    assert all(torch.equal(state["loss"][k], other["loss"][k]) for k in state["loss"])
    # the checkpoint's policy (sota_scripts/evaluate.py's): the final evaluation, seeded as the run seeds it
    policy, ckpt = load_policy(tmp_path / "straight")
    assert isinstance(policy, DTEvalPolicy) and policy.target == pytest.approx(float(state["loss"]["target_return"]))
    env = GymnasiumEvalEnv("HalfCheetah-v5", seed=10_000 + 60)
    out = evaluate(env, policy, num_episodes=1, max_steps=25)
    env.close()
    assert out["return"] == evals(tmp_path / "straight")[-1]["return"]


def _episode_returns(path: Path) -> list[float]:
    from torchrl_atq.recipes.data.readers import read_d4rl_hdf5

    return read_d4rl_hdf5(path).episode_returns().tolist()


def test_target_return_default_is_a_multiple_of_the_best_episode():
    ds = _dataset([3.0, 1.0, -8.0, -2.0], [0, 0, 1, 1])
    assert target_return({"target_return": None, "target_return_factor": 1.2}, ds) == pytest.approx(4.8)
    assert target_return({"target_return": 50.0, "target_return_factor": 1.2}, ds) == 50.0
    negative = _dataset([-3.0, -1.0], [0, 1])
    assert target_return({"target_return": None, "target_return_factor": 1.5}, negative) == pytest.approx(-0.5)


def test_dt_keeps_its_own_sizes_under_the_offline_study_preset():
    """The CPU study preset sets the recipe's batch (256) and networks (2 x 64); DT stays at TorchRL's."""
    from torchrl_atq.recipes.factories import algo_settings

    with initialize_config_dir(config_dir=str(OFFLINE_CONF), version_base="1.3"):
        cfg = compose("offline", overrides=["experiment=cpu_offline_study_medium_replay", "algo=dt"])
    assert cfg.optim.batch_size == 256 and cfg.network.num_cells == 64
    settings = algo_settings(cfg)
    assert (settings["n_embd"], settings["n_layer"], settings["n_head"], settings["context"]) == (128, 3, 1, 20)
    assert (settings["lr"], settings["weight_decay"], settings["warmup_steps"], settings["grad_clip"]) == (
        1e-4,
        5e-4,
        10_000,
        0.25,
    )
    ds = _dataset([1.0] * 7, [0, 0, 0, 1, 1, 1, 1])
    batches = ALGORITHMS["dt"].make_batches(settings, ds, batch_size=cfg.optim.batch_size, device="cpu", seed=0)
    assert batches.sample().batch_size == torch.Size([64, 20])
