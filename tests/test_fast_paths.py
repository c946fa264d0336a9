"""The loop's fast paths give what the slow ones gave: the Gymnasium evaluation env (same returns as a
TorchRL rollout), the sampler's cached weights (same as the estimators'), the level law's cache (never
handed out), and the online replay buffer keeping only what the loss reads."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest
import torch
from conf_dirs import ONLINE_CONF
from hydra import compose, initialize_config_dir
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_atq import SobolNormalSampler
from torchrl_atq.estimators import draw_level, estimator_weights, level_probabilities
from torchrl_atq.recipes.training.envs import env_specs, make_env
from torchrl_atq.recipes.training.evaluation import GymnasiumEvalEnv, evaluate
from torchrl_atq.recipes.training.models import make_sac_models

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(
    "env_id, max_episode_steps", [("HalfCheetah-v5", 40), ("Hopper-v5", None), ("InvertedPendulum-v5", 1000)]
)
def test_gymnasium_eval_env_gives_the_torchrl_rollout_returns(env_id, max_episode_steps):
    torch.manual_seed(0)
    slow = make_env(env_id, seed=7, max_episode_steps=max_episode_steps)
    specs = env_specs(slow)
    actor, _ = make_sac_models(specs["obs_dim"], specs["action_spec"], num_cells=16)
    fast = GymnasiumEvalEnv(env_id, seed=7, max_episode_steps=max_episode_steps)
    for reseed in (None, 123):  # seeded at construction, then as the offline recipe reseeds before an eval
        if reseed is not None:
            slow.set_seed(reseed)
            fast.set_seed(reseed)
        a = evaluate(slow, actor, num_episodes=3, max_steps=60)
        b = evaluate(fast, actor, num_episodes=3, max_steps=60)
        assert a == b  # returns, their std and lengths, bit for bit
    assert a["length"] <= 60
    slow.close()
    fast.close()


@pytest.mark.parametrize("env_id", ["HalfCheetah-v5", "Hopper-v5", "InvertedPendulum-v5"])
def test_side_by_side_evaluation_plays_each_copy_s_episodes_as_one_env_alone(env_id):
    """``num_envs=k``: episode j is the (j // k)-th episode of copy j % k, seeded seed + (j % k), whatever
    the other copies do (HalfCheetah's are cut at max_steps, Hopper's and InvertedPendulum's terminate,
    InvertedPendulum's at different steps)."""
    torch.manual_seed(0)
    probe = make_env(env_id)
    specs = env_specs(probe)
    probe.close()
    actor, _ = make_sac_models(specs["obs_dim"], specs["action_spec"], num_cells=16)
    k, n, seed = 3, 7, 11
    batched = GymnasiumEvalEnv(env_id, seed=seed, max_episode_steps=80, num_envs=k)
    out = evaluate(batched, actor, num_episodes=n, max_steps=60)
    batched.set_seed(seed)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        episodes = batched.episodes(actor, n, max_steps=60)
    batched.close()
    alone = []
    for i in range(k):
        env = GymnasiumEvalEnv(env_id, seed=seed + i, max_episode_steps=80)
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            alone.append(env.episodes(actor, len(range(i, n, k)), max_steps=60))
        env.close()
    expected = [alone[j % k][j // k] for j in range(n)]
    assert [length for _, length in episodes] == [length for _, length in expected]
    # the same episodes; the actions only differ by the rounding of a batched matmul (float32)
    assert [r for r, _ in episodes] == pytest.approx([r for r, _ in expected], rel=1e-4, abs=1e-4)
    assert out["returns"] == [r for r, _ in episodes]  # evaluate() reports them in episode order
    lengths = {length for _, length in episodes}
    assert max(lengths) <= 60 and (env_id != "InvertedPendulum-v5" or len(lengths) > 1)  # ends at different steps


def test_side_by_side_evaluation_refuses_a_bad_number_of_envs():
    with pytest.raises(ValueError, match="num_envs must be an int >= 1"):
        GymnasiumEvalEnv("InvertedPendulum-v5", num_envs=0)


def test_side_by_side_collection_gives_each_copy_the_transitions_of_one_env_alone():
    """make_env(num_envs=k) through a TorchRL Collector: copy i's rows are, episode by episode, those of a
    Gymnasium env seeded seed + i replayed action by action: the same observations, rewards, terminations
    and truncations (Hopper terminates, TimeLimit truncates at max_episode_steps), with RewardSum and
    StepCounter restarting at every episode. Each episode starts from one of that env's next two resets:
    in the collector's random frames (init_random_frames) TorchRL 0.14.1 resets a copy whose episode
    ended a second time (measured: every such episode end in the first batch, none after), which draws
    another initial state from the same distribution and leaves every transition exact."""
    import gymnasium as gym
    import numpy as np
    from torchrl.collectors import Collector

    name, k, limit, seed = "Hopper-v5", 3, 12, 5
    torch.manual_seed(0)
    env = make_env(name, seed=seed, max_episode_steps=limit, num_envs=k)
    probe = make_env(name)
    specs = env_specs(probe)
    probe.close()
    actor, _ = make_sac_models(specs["obs_dim"], specs["action_spec"], num_cells=16)
    collector = Collector(env, actor, frames_per_batch=k * 40, total_frames=k * 120, init_random_frames=k * 40)
    td = torch.cat(list(collector), -1)  # [copies, time]
    collector.shutdown()
    assert td.shape == (k, 120)
    assert td["next", "truncated"].any() and td["next", "terminated"].any()
    extra_resets = {"terminated": [], "truncated": []}
    for i in range(k):
        alone = gym.make(name, max_episode_steps=limit)
        alone.reset(seed=seed + i)  # set_seed, as GymEnv.set_seed does; the collector then resets
        obs, _ = alone.reset()
        ret, steps, ended = 0.0, 0, None
        for t in range(td.shape[1]):
            row = td[i, t]
            if ended is not None:  # a new episode: this reset or the next one
                extra = 0
                while not np.allclose(row["observation"].numpy(), obs, atol=1e-5) and extra < 2:
                    obs, _ = alone.reset()
                    extra += 1
                extra_resets[ended].append(extra)
                ended = None
            assert torch.allclose(row["observation"], torch.as_tensor(obs, dtype=torch.float32), atol=1e-5), (i, t)
            obs, reward, terminated, truncated, _ = alone.step(row["action"].double().numpy())
            ret, steps = ret + reward, steps + 1
            assert torch.allclose(row["next", "observation"], torch.as_tensor(obs, dtype=torch.float32), atol=1e-5)
            assert row["next", "reward"].item() == pytest.approx(reward, abs=1e-5)
            assert (bool(row["next", "terminated"]), bool(row["next", "truncated"])) == (terminated, truncated)
            assert row["next", "episode_reward"].item() == pytest.approx(ret, abs=1e-3)
            assert row["next", "step_count"].item() == steps
            if terminated or truncated:
                ended = "terminated" if terminated else "truncated"
                obs, _ = alone.reset()
                ret, steps = 0.0, 0
        alone.close()
    assert set(extra_resets["terminated"]) <= {0, 1} and set(extra_resets["truncated"]) <= {0, 1}
    assert extra_resets["terminated"] and extra_resets["truncated"]
    assert sum(extra_resets["truncated"]) < len(extra_resets["truncated"]) / 2  # the policy's frames: one reset


@pytest.mark.parametrize("estimator", ["atq", "atq_mc", "qmc", "mc", "stochastic_qmc"])
def test_sampler_weights_are_the_estimators_whatever_the_order_of_levels(estimator):
    gen = torch.Generator().manual_seed(0)
    sampler = SobolNormalSampler(max_level=5, estimator=estimator, dim=3, generator=gen)
    twin = torch.Generator().manual_seed(0)  # replays the sampler's stream: xi, then the points
    for b in (3, 1, 3, 0, 4, 1):
        sampler.base_level = b
        noise, weights = sampler.sample()
        xi = None
        if estimator in ("atq", "atq_mc", "stochastic_qmc"):
            xi = draw_level(5, sampler.effective_base_level, generator=twin)
        assert sampler.last_xi == xi
        full = estimator_weights(estimator, 5, b, xi)
        expected = full[full != 0].to(weights.dtype)
        assert torch.equal(weights, expected)
        assert noise.shape == (weights.numel(), 3)
        n = full.numel()
        if estimator in ("mc", "atq_mc"):
            torch.randn(n, 3, generator=twin, dtype=torch.float64)
        else:
            from torchrl_atq.qmc import scrambled_sobol_normal

            scrambled_sobol_normal(n, 3, "owen", generator=twin)
        weights.mul_(0.0)  # the caller's copy: the next draw's weights are not affected
    assert torch.equal(gen.get_state(), twin.get_state())


def test_level_law_cache_is_not_handed_out():
    p = level_probabilities(6, 2)
    p.zero_()
    assert level_probabilities(6, 2).tolist() == [0.5, 0.25, 0.125, 0.125]


@pytest.mark.slow
def test_online_replay_buffer_keeps_what_the_loss_reads(tmp_path):
    from torchrl_atq.recipes.data.rollouts import load_buffer_rows
    from torchrl_atq.recipes.factories import replay_keys

    spec = importlib.util.spec_from_file_location("atq_sac_online", ROOT / "sota_scripts" / "atq_sac_online.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    overrides = [
        "env=hopper",
        "collector.total_frames=200",
        "collector.init_random_frames=100",
        "collector.frames_per_batch=50",
        "optim.batch_size=16",
        "network.num_cells=16",
        "eval.interval_frames=0",
        "eval.episodes=1",
        "progress_bar=false",
        "estimator.max_level=3",
    ]
    with initialize_config_dir(config_dir=str(ONLINE_CONF), version_base="1.3"):
        summary = script.train(compose("online", overrides=overrides), tmp_path)
    from tensordict import TensorDict

    storage = TensorDict.load_memmap(Path(summary["checkpoint"]) / "replay_buffer" / "storage")
    stored = {k if isinstance(k, str) else tuple(k) for k in storage.keys(True, True)}
    actor, qvalue = make_sac_models(11, make_env("Hopper-v5").action_spec, num_cells=8)
    from torchrl_atq.recipes.training.models import make_atq_loss

    expected = set(replay_keys(make_atq_loss(actor, qvalue, estimator="atq", max_level=3, seed=0)))
    assert stored == expected | {"index"}  # TensorDictReplayBuffer writes its own 'index'
    rows = load_buffer_rows(Path(summary["checkpoint"]) / "replay_buffer")  # what make_dataset.py reads
    assert len(rows["observations"]) == 200
