"""PPO and RPO of the online recipe (torchrl_atq/recipes/algorithms/ppo.py, rpo.py): the observation
normalizer, the learner's schedule and state, RPO's perturbation, a short collector run, the checks."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_atq.recipes.algorithms import ppo, rpo
from torchrl_atq.recipes.algorithms.base import get_algorithm
from torchrl_atq.recipes.config import Checker
from torchrl_atq.recipes.training.envs import make_env

CONF = Path(__file__).resolve().parents[1] / "conf" / "online" / "algo"
ALGOS = {"ppo": ppo, "rpo": rpo}
SMALL = {"frames_per_batch": 256, "num_epochs": 2, "minibatch_size": 64}


@pytest.fixture(scope="module")
def env():
    env = make_env("Pendulum-v1", seed=0)
    yield env
    env.close()


def build(algo="ppo", total_frames=2560, seed=0, torch_seed=0, **overrides):
    """``(actor, critic, loss, learner)`` on Pendulum-v1 (obs 3, action 1 in [-2, 2])."""
    module = ALGOS[algo]
    settings = {**module.DEFAULTS, **SMALL, **overrides}
    torch.manual_seed(torch_seed)
    action_spec = make_env("Pendulum-v1").action_spec
    actor, critic = module.make_models(settings, 3, action_spec, None, "cpu")
    common = {"gamma": 0.99, "device": "cpu", "total_frames": total_frames, "seed": seed}
    loss = module.make_loss(settings, actor, critic, common)
    return actor, critic, loss, module.make_learner(settings, loss, common)


def collect(env, actor, frames=256, seed=0):
    env.set_seed(seed)
    with torch.no_grad():
        return env.rollout(frames, actor, break_when_any_done=False)


def spy_loss(monkeypatch, learner):
    """Record every output of the learner's loss."""
    outputs = []
    forward = learner.loss.forward

    def recorded(td):
        out = forward(td)
        outputs.append(out.detach())
        return out

    monkeypatch.setattr(learner.loss, "forward", recorded)
    return outputs


def test_normalizer_matches_numpy_over_concatenated_batches():
    rng = np.random.default_rng(0)
    batches = [rng.normal(loc=3.0 * i, scale=1.0 + i, size=(n, 4)) for i, n in enumerate((7, 1, 300, 45))]
    norm = ppo.ObservationNormalizer(4)
    seen = []
    for batch in batches:
        norm.update(torch.as_tensor(batch, dtype=torch.float32))
        seen.append(batch.astype(np.float32).astype(np.float64))
        data = np.concatenate(seen)
        np.testing.assert_allclose(norm.loc.numpy(), data.mean(0), rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(norm.var.numpy(), data.var(0), rtol=1e-10, atol=1e-12)
        assert int(norm.count) == len(data)
    # forward: (x - mean) / sqrt(max(var, 1e-2)), clipped at +-10; the statistics do not move
    x = torch.tensor([[0.0, 1.0, 100.0, -100.0]])
    expected = ((x.double() - norm.loc) / norm.var.clamp_min(1e-2).sqrt()).clamp(-10, 10).float()
    before = [b.clone() for b in norm.buffers()]
    assert torch.allclose(norm(x), expected)
    assert all(torch.equal(a, b) for a, b in zip(before, norm.buffers(), strict=True))
    tiny = ppo.ObservationNormalizer(1)
    tiny.update(torch.tensor([[5.0], [5.0]]))
    assert tiny(torch.tensor([[5.5]])).item() == pytest.approx(5.0)  # std floor sqrt(1e-2) = 0.1


def test_statistics_move_only_in_learn_and_are_shared(env):
    actor, critic, loss, learner = build()
    norm = learner.normalizer
    find = ppo.find_module
    assert norm is find(critic, ppo.ObservationNormalizer) is find(actor, ppo.ObservationNormalizer)
    batch = collect(env, actor)
    assert int(norm.count) == 0  # the collection's forward calls left it
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        actor(batch[:5].select("observation").clone())
        critic(batch[:5].select("observation").clone())
    assert int(norm.count) == 0
    learner.learn(batch)
    assert int(norm.count) == 256
    obs = batch["observation"].double()
    assert torch.allclose(norm.loc, obs.mean(0)) and torch.allclose(norm.var, obs.var(0, unbiased=False))
    # the loss's functional copies of both networks hold the same statistics
    for params in (loss.actor_network_params, loss.critic_network_params):
        counts = [v for k, v in params.items(True, True) if k[-1] == "count"]
        assert len(counts) == 1 and counts[0].item() == 256


def test_first_minibatch_ratio_is_one(env, monkeypatch):
    actor, _, _, learner = build()
    batch = collect(env, actor)
    # the new statistics change the log-probs: without their recomputation the ratio would not be 1
    prepared = build()[3].prepare(batch)
    assert (prepared["action_log_prob"] - batch["action_log_prob"]).abs().max() > 1e-2
    outputs = spy_loss(monkeypatch, learner)
    learner.learn(batch)
    first = outputs[0]
    assert first["max_ratio"].item() == pytest.approx(1.0, abs=1e-5)
    assert first["mean_ratio"].item() == pytest.approx(1.0, abs=1e-6)
    assert abs(first["kl_approx"].item()) < 1e-6 and first["clip_fraction"].item() == 0.0
    assert outputs[-1]["kl_approx"].abs().item() > 1e-6  # later minibatches see a changed policy


@pytest.mark.parametrize("anneal", [True, False])
def test_lr_anneals_linearly_to_zero(env, anneal):
    actor, _, _, learner = build(total_frames=3 * 256 + 100, anneal_lr=anneal)
    total = 3 * 2 * 4
    assert learner.total_updates == total
    lrs = []
    step = learner.optimizer.step

    def recorded(*args, **kwargs):
        lrs.append(learner.optimizer.param_groups[0]["lr"])
        return step(*args, **kwargs)

    learner.optimizer.step = recorded
    batch = collect(env, actor)
    means = [learner.learn(batch)["lr"].item() for _ in range(3)]
    expected = [3e-4 * (1 - k / total) if anneal else 3e-4 for k in range(total)]
    assert lrs == pytest.approx(expected, rel=1e-12, abs=0.0)
    assert means == pytest.approx([np.mean(expected[i * 8 : (i + 1) * 8]) for i in range(3)], rel=1e-6)
    assert learner.optimizer.param_groups[0]["lr"] == (0.0 if anneal else 3e-4) == learner.current_lr()


@pytest.mark.parametrize(("epochs", "minibatch"), [(2, 64), (3, 128), (1, 256)])
def test_optimizer_steps_per_learn(env, epochs, minibatch):
    actor, _, _, learner = build(num_epochs=epochs, minibatch_size=minibatch)
    steps = []
    step = learner.optimizer.step
    learner.optimizer.step = lambda *a, **k: (steps.append(1), step(*a, **k))[1]
    learner.learn(collect(env, actor))
    assert len(steps) == learner.num_updates == epochs * (256 // minibatch)


def test_minibatches_are_permutations_each_epoch(env, monkeypatch):
    actor, _, _, learner = build(num_epochs=3)
    batch = collect(env, actor)
    batch["frame"] = torch.arange(256)
    seen = []
    forward = learner.loss.forward

    def recorded(td):
        seen.append(td["frame"].clone())
        return forward(td)

    monkeypatch.setattr(learner.loss, "forward", recorded)
    learner.learn(batch)
    epochs = [torch.cat(seen[i * 4 : (i + 1) * 4]) for i in range(3)]
    for frames in epochs:
        assert torch.equal(frames.sort().values, torch.arange(256))
    assert not torch.equal(epochs[0], epochs[1]) and not torch.equal(epochs[1], epochs[2])


def test_rpo_noise_only_in_learn_and_uniform(env, monkeypatch):
    actor, _, _, learner = build("rpo", num_epochs=4)
    noise = ppo.find_module(actor, rpo.UniformLocNoise)
    assert learner.perturbation is noise and noise.alpha == 0.5
    batch = collect(env, actor)
    # outside learn: the identity (collection and evaluation see the actor's own loc)
    with torch.no_grad():
        loc_a, loc_b = (actor(batch.select("observation").clone())["loc"] for _ in range(2))
    assert torch.equal(loc_a, loc_b)
    draws = []
    forward = noise.forward

    def recorded(loc):
        out = forward(loc)
        draws.append((out - loc).detach() if noise.active else None)
        return out

    monkeypatch.setattr(noise, "forward", recorded)
    outputs = spy_loss(monkeypatch, learner)
    torch.manual_seed(123)
    state = torch.random.get_rng_state()
    learner.learn(batch)
    assert torch.equal(torch.random.get_rng_state(), state)  # drawn from the learner's generator
    assert not noise.active
    inside = [d for d in draws if d is not None]
    assert len(inside) == learner.num_updates == 16  # one draw per update, only in the loss
    assert draws[0] is None and draws.count(None) == 1  # the log-probs' recomputation ran unperturbed
    z = torch.cat(inside).flatten().double()
    n = z.numel()
    assert n == 16 * 64
    assert z.abs().max() <= 0.5 and z.max() > 0.49 and z.min() < -0.49
    # U(-a, a): mean 0 with sd a / sqrt(3n); E[z^2] = a^2 / 3 with sd sqrt(4 / 45) a^2 / sqrt(n); 5 sd
    assert abs(z.mean().item()) < 5 * 0.5 / math.sqrt(3 * n)
    assert abs(z.pow(2).mean().item() - 0.25 / 3) < 5 * math.sqrt(4 / 45) * 0.25 / math.sqrt(n)
    # the noise enters the loss's log-prob: the first ratio is not 1 (it is for PPO)
    assert abs(outputs[0]["kl_approx"].item()) > 1e-4
    with torch.no_grad():
        actor.get_dist(batch)
    assert draws[-1] is None


def _outputs(actor, critic, obs):
    td = obs.clone()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        actor(td)
        critic(td)
    return td.select("action", "loc", "scale", "state_value")


@pytest.mark.parametrize("algo", ["ppo", "rpo"])
def test_state_dict_round_trip(env, algo):
    actor, critic, loss, learner = build(algo)
    batches = [collect(env, actor, seed=i) for i in range(3)]  # the first policy's: the same for both runs
    learner.learn(batches[0])
    learner.learn(batches[1])
    buffer = io.BytesIO()
    torch.save({"loss": loss.state_dict(), "learner": learner.state_dict()}, buffer)
    obs = batches[2][:20].select("observation")
    saved_outputs = _outputs(actor, critic, obs)
    actor2, critic2, loss2, learner2 = build(algo, torch_seed=1, seed=5)
    assert not torch.equal(_outputs(actor2, critic2, obs)["loc"], saved_outputs["loc"])
    buffer.seek(0)
    state = torch.load(buffer, weights_only=True)
    loss2.load_state_dict(state["loss"])
    learner2.load_state_dict(state["learner"])
    assert (_outputs(actor2, critic2, obs) == saved_outputs).all()
    assert learner2.num_updates == learner.num_updates and learner2.current_lr() == learner.current_lr()
    # the learner's state alone restores the statistics too
    learner3 = build(algo, torch_seed=2)[3]
    learner3.load_state_dict(state["learner"])
    assert torch.equal(learner3.normalizer.loc, learner.normalizer.loc) and learner3.normalizer.count == 512
    torch.manual_seed(1)
    out = learner.learn(batches[2].clone())
    torch.manual_seed(2)  # the learner does not read torch's global random state
    out2 = learner2.learn(batches[2].clone())
    assert (out == out2).all()
    for a, b in zip(loss.state_dict().values(), loss2.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    assert (_outputs(actor, critic, obs) == _outputs(actor2, critic2, obs)).all()
    assert torch.equal(learner.normalizer.var, learner2.normalizer.var)


@pytest.mark.parametrize("num_envs", [1, 2])
def test_short_collector_run(num_envs):
    actor, critic, loss, learner = build(num_epochs=2, total_frames=768)
    env = make_env("Pendulum-v1", seed=0, num_envs=num_envs)
    collector = Collector(env, actor, frames_per_batch=256, total_frames=768)
    start = [p.detach().clone() for p in loss.parameters()]
    shapes = []
    try:
        for batch in collector:
            shapes.append(tuple(batch.shape))
            out = learner.learn(batch)
            assert all(math.isfinite(v.item()) for v in out.values()), out
    finally:
        collector.shutdown()
    assert shapes == [(256,)] * 3 if num_envs == 1 else [(2, 128)] * 3
    assert learner.num_updates == learner.total_updates == 3 * 2 * 4 and learner.current_lr() == 0.0
    assert int(learner.normalizer.count) == 768
    assert all(not torch.equal(a, b) for a, b in zip(start, loss.parameters(), strict=True))


BAD = [
    ("frames_per_batch", 0),
    ("num_epochs", 1.5),
    ("minibatch_size", -1),
    ("gae_lambda", 1.5),
    ("clip_epsilon", 0.0),
    ("critic_coeff", -1.0),
    ("entropy_coeff", -0.1),
    ("loss_critic_type", "huber"),
    ("lr", 0.0),
    ("adam_eps", 0),
    ("anneal_lr", "yes"),
    ("max_grad_norm", 0.0),
    ("num_cells", 0),
    ("depth", 0),
    ("activation", "sigmoid"),
    ("normalize_observations", "true"),
]


@pytest.mark.parametrize("algo", ["ppo", "rpo"])
def test_check_refuses_bad_values(algo):
    module = ALGOS[algo]
    c = Checker()
    module.check(module.DEFAULTS, c)
    assert c.errors == []
    bad = BAD + ([("rpo_alpha", -0.5)] if algo == "rpo" else [])
    for key, value in bad:
        c = Checker()
        module.check({**module.DEFAULTS, key: value}, c)
        assert len(c.errors) == 1 and c.errors[0].startswith(f"algo.{key} must be"), (key, c.errors)
        assert repr(value) in c.errors[0]
    c = Checker()
    module.check({**module.DEFAULTS, "minibatch_size": 100}, c)
    assert c.errors == ["algo.minibatch_size must divide algo.frames_per_batch, got 100 and 2048."]


@pytest.mark.parametrize("algo", ["ppo", "rpo"])
def test_conf_and_registry(algo):
    conf = OmegaConf.load(CONF / f"{algo}.yaml")
    assert OmegaConf.to_container(conf.algo) == ALGOS[algo].DEFAULTS
    assert OmegaConf.to_container(conf.defaults) == [{"override /estimator": "sac"}]
    entry = get_algorithm(algo, recipe="online")
    assert entry.on_policy and not entry.accepts_estimator and entry.label("sac") == algo
    assert set(entry.logged_keys) >= {"loss_objective", "loss_critic", "kl_approx", "clip_fraction", "lr"}


def test_rpo_actor_is_a_normal_whose_samples_the_env_clips():
    """RPO's actor is CleanRL's: Normal samples beyond the bounds are stored as sampled, with the sample's
    log-prob, and the env executes them clipped: the same steps as the clipped actions given to an env
    that does not clip, and other steps than the raw ones (HalfCheetah's control cost)."""
    assert rpo.DEFAULTS["distribution"] == "normal" and ppo.DEFAULTS["distribution"] == "tanh_normal"
    settings = {**rpo.DEFAULTS, **SMALL}
    clipping = make_env("HalfCheetah-v5", seed=0, clip_actions=True)
    torch.manual_seed(0)
    actor, critic = rpo.make_models(settings, 17, clipping.action_spec, None, "cpu")
    common = {"gamma": 0.99, "device": "cpu", "total_frames": 2560, "seed": 0}
    loss = rpo.make_loss(settings, actor, critic, common)
    with torch.no_grad():
        batch = clipping.rollout(30, actor)
        log_prob = actor.get_dist(batch).log_prob(batch["action"])
    actions = batch["action"]
    assert (actions.abs() > 1).float().mean() > 0.2  # scale 1 at the start: a third of the samples leave [-1, 1]
    torch.testing.assert_close(batch[loss.tensor_keys.sample_log_prob], log_prob)

    def replay(given):
        plain = make_env("HalfCheetah-v5", seed=0)
        td, rewards = plain.reset(), []
        for a in given:
            td["action"] = a
            td = plain.step(td)
            rewards.append(td["next", "reward"])
            td = td["next"].clone()
        return torch.stack(rewards)

    torch.testing.assert_close(replay(actions.clamp(-1, 1)), batch["next", "reward"], rtol=0, atol=0)
    assert not torch.allclose(replay(actions), batch["next", "reward"])


def test_evaluation_clips_actions_to_the_action_space():
    """The evaluation env executes an out-of-bounds deterministic action (a Normal actor's mean) clipped,
    and a bounded action unchanged."""
    from tensordict.nn import TensorDictModule

    from torchrl_atq.recipes.training.evaluation import GymnasiumEvalEnv

    def constant(value):
        return TensorDictModule(lambda obs: torch.full((*obs.shape[:-1], 6), value), ["observation"], ["action"])

    returns = {}
    for value in (5.0, 1.0, 0.5):
        env = GymnasiumEvalEnv("HalfCheetah-v5", seed=0, max_episode_steps=20)
        returns[value] = env.episode(constant(value), 20)[0]
        env.close()
    assert returns[5.0] == returns[1.0] != returns[0.5]


def test_rpo_on_the_tanh_normal_is_still_a_setting(env):
    """``algo.distribution=tanh_normal`` gives RPO PPO's TanhNormal actor, its actions within the bounds."""
    actor, *_ = build("rpo", distribution="tanh_normal")
    batch = collect(env, actor)
    assert batch["action"].abs().max() <= 2.0
    with pytest.raises(ValueError, match="algo.distribution must be one of tanh_normal, normal"):
        build("rpo", distribution="beta")


@pytest.mark.slow
def test_ppo_learns_inverted_pendulum():
    """6k frames of PPO on InvertedPendulum-v5, its defaults but for 512-frame batches (12 batches of
    80 updates: 20-40 s on the loaded 2-core CPU; 20k frames of 2048 took 75-135 s)."""
    torch.manual_seed(0)
    env = make_env("InvertedPendulum-v5", seed=0)
    settings = {**ppo.DEFAULTS, "frames_per_batch": 512}
    actor, critic = ppo.make_models(settings, 4, env.action_spec, None, "cpu")
    common = {"gamma": 0.99, "device": "cpu", "total_frames": 6144, "seed": 0}
    learner = ppo.make_learner(settings, ppo.make_loss(settings, actor, critic, common), common)
    evaluation = make_env("InvertedPendulum-v5", seed=100)

    def mean_return(policy, episodes=5):
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            return np.mean([evaluation.rollout(1000, policy)["next", "reward"].sum().item() for _ in range(episodes)])

    untrained = mean_return(actor)
    random = mean_return(None, 10)
    collector = Collector(env, actor, frames_per_batch=512, total_frames=6144)
    for batch in collector:
        learner.learn(batch)
    collector.shutdown()
    trained = mean_return(actor)
    assert trained > max(5 * random, 2 * untrained), (trained, random, untrained)
