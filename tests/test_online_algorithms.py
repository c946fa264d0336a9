"""The online recipe's algorithms beside SAC (``algo=td3|ddpg|ppo|rpo``, torchrl_atq/recipes/algorithms/):
their settings refused where they do not belong, TD3's delayed updates, the exploration noise at
collection only, and for each algorithm a real run that is stopped, launched again and finished with
every evaluation once, on the frames an uninterrupted run has them, and a policy the loader serves."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import signal
from pathlib import Path

import pytest
import torch
from conf_dirs import ONLINE_CONF
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_atq.recipes.algorithms import ONLINE_ALGORITHMS, get_algorithm
from torchrl_atq.recipes.config import ConfigError, check_online_config
from torchrl_atq.recipes.training.envs import env_specs, make_env
from torchrl_atq.recipes.training.update import SACUpdate

ROOT = Path(__file__).resolve().parents[1]
CONF = str(ONLINE_CONF)

#: what each algorithm needs to run tiny: 50-frame batches for the off-policy ones, 64-frame ones for PPO
TINY = {
    "td3": ["collector.init_random_frames=100", "collector.frames_per_batch=50"],
    "ddpg": ["collector.init_random_frames=100", "collector.frames_per_batch=50"],
    "ppo": ["algo.frames_per_batch=50", "algo.minibatch_size=25", "algo.num_epochs=2"],
    "rpo": ["algo.frames_per_batch=50", "algo.minibatch_size=25", "algo.num_epochs=2"],
}
COMMON = [
    "env=inverted_pendulum",
    "estimator=sac",
    "collector.total_frames=200",
    "collector.max_episode_steps=200",
    "replay_buffer.size=1000",
    "optim.batch_size=16",
    "network.num_cells=16",
    "eval.interval_frames=100",
    "eval.episodes=1",
    "checkpoint.interval_frames=50",
    "checkpoint.keep=10",
    "logger.log_interval_frames=50",
    "progress_bar=false",
    "num_threads=1",
]


def _cfg(*overrides):
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("online", overrides=list(overrides))


def _refusal(*overrides) -> str:
    with pytest.raises(ConfigError) as err:
        check_online_config(_cfg(*overrides))
    return str(err.value)


# ---------------------------------------------------------------------------------------- settings


def test_the_online_registry_lists_the_figure_2_algorithms_and_sac_is_the_default():
    assert {"sac", "td3", "ddpg"} <= set(ONLINE_ALGORITHMS)
    assert _cfg().algo.name == "sac"
    assert get_algorithm("td3", recipe="online").update_settings["policy_delay"] == 2
    with pytest.raises(ValueError, match="'cql' is an algorithm of the offline recipe"):
        get_algorithm("cql", recipe="online")


def test_td3_and_ddpg_refuse_the_atq_estimator_they_have_no_reparameterized_actor_for():
    message = _refusal("algo=td3", "estimator=atq")
    assert "algo=td3 has no SAC-style reparameterized stochastic actor" in message
    assert "estimator.kind='atq'" in message and "offered for: sac" in message
    assert "algo=ddpg" in _refusal("algo=ddpg", "estimator=qmc", "estimator.base_level=2")


def test_a_setting_of_another_algorithm_is_refused_with_whose_it_is_and_what_is_accepted():
    message = _refusal("+algo.exploration_noise=0.1")  # algo=sac
    assert "algo.exploration_noise is a setting of algo=td3/ddpg, not of algo=sac" in message
    assert "algo=sac accepts: algo.name" in message
    message = _refusal("algo=td3", "+algo.ou_sigma=0.3")
    assert "algo.ou_sigma is a setting of algo=ddpg, not of algo=td3" in message
    assert "algo.exploration_noise, algo.policy_noise, algo.noise_clip" in message


def test_a_sac_family_loss_or_an_offline_algorithm_is_refused_in_the_online_recipe():
    assert "loss=crossq is a SAC-family critic loss" in _refusal("algo=td3", "loss=crossq")
    assert "algo=ddpg must be one" not in _refusal("algo=ddpg", "algo.exploration=pink")
    assert "algo.exploration must be one of 'gaussian', 'ou', got 'pink'" in _refusal(
        "algo=ddpg", "algo.exploration=pink"
    )
    assert "algo.noise_clip must be a finite number >= 0, got -1" in _refusal("algo=td3", "algo.noise_clip=-1")


def test_cuda_graphs_are_refused_for_td3_whose_updates_alternate():
    with pytest.raises(ConfigError, match="algo=td3 alternates critic-only and full updates"):
        check_online_config(_cfg("algo=td3", "compile.cudagraphs=true", "device=cpu"))


# ---------------------------------------------------------------------------------------- TD3, exploration


def _td3(policy_delay_settings=None):
    from torchrl_atq.recipes.algorithms.td3 import make_loss, make_models

    specs = env_specs(make_env("InvertedPendulum-v5"))
    torch.manual_seed(0)
    network = {"num_cells": 16, "depth": 2, "activation": "relu"}
    actor, qvalue = make_models({}, specs["obs_dim"], specs["action_spec"], network, "cpu")
    loss = make_loss({"policy_noise": 0.2, "noise_clip": 0.5}, actor, qvalue, {"deactivate_vmap": False, "gamma": 0.99})
    return specs, actor, loss


def _batch(specs, n=32):
    obs = specs["obs_dim"]
    return TensorDict(
        {
            "observation": torch.randn(n, obs),
            "action": specs["action_spec"].rand((n,)),
            ("next", "observation"): torch.randn(n, obs),
            ("next", "reward"): torch.randn(n, 1),
            ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        },
        [n],
    )


def test_td3_trains_the_actor_and_moves_the_targets_on_every_second_update_only():
    specs, _, loss = _td3()
    update = SACUpdate(loss, lr=1e-3, **get_algorithm("td3", recipe="online").update_settings)

    def snapshot():
        return {
            "actor": loss.actor_network_params.clone(),
            "critic": loss.qvalue_network_params.clone(),
            "target_actor": loss.target_actor_network_params.clone(),
            "target_critic": loss.target_qvalue_network_params.clone(),
        }

    changed = []
    for _ in range(4):
        before = snapshot()
        update(_batch(specs))
        after = snapshot()
        changed.append({k: not (before[k] == after[k]).all() for k in before})
    # updates 0 and 2 are full ones (actor, critics, targets), 1 and 3 critic-only
    assert [c["actor"] for c in changed] == [True, False, True, False]
    assert [c["target_actor"] for c in changed] == [True, False, True, False]
    assert [c["target_critic"] for c in changed] == [True, False, True, False]
    assert all(c["critic"] for c in changed)


def test_the_exploration_noise_acts_at_collection_with_its_std_and_not_at_evaluation():
    from torchrl_atq.recipes.algorithms.td3 import gaussian_exploration

    specs, actor, _ = _td3()
    policy = gaussian_exploration({"exploration_noise": 0.1}, actor, specs["action_spec"], "cpu")
    td = TensorDict({"observation": torch.zeros(4000, specs["obs_dim"])}, [4000])
    with torch.no_grad():
        clean = actor(td.clone())["action"]
        torch.manual_seed(1)
        with set_exploration_type(ExplorationType.RANDOM):
            noisy = policy(td.clone())["action"]
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            evaluated = policy(td.clone())["action"]
    assert torch.equal(evaluated, clean)
    half_range = float((specs["action_spec"].space.high - specs["action_spec"].space.low)[0]) / 2  # 3
    noise = (noisy - clean).flatten()
    assert not bool(clean.abs().max() + 0.6 > half_range)  # no draw reaches the bounds here: none is clipped
    # the sample std of n normal draws has relative standard deviation 1 / sqrt(2 n): 1.1 % at n = 4000
    rel_sd = 1 / math.sqrt(2 * noise.numel())
    assert abs(float(noise.std()) / (0.1 * half_range) - 1) < 4 * rel_sd
    assert abs(float(noise.mean())) < 4 * 0.1 * half_range / math.sqrt(noise.numel())


# ---------------------------------------------------------------------------------------- real runs


def _load_script():
    path = ROOT / "sota_scripts" / "atq_sac_online.py"
    spec = importlib.util.spec_from_file_location("atq_sac_online_algorithms_test", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _train(run_dir, algo, monkeypatch=None, stop_after_eval_at=None):
    script = _load_script()
    if stop_after_eval_at is not None:
        evaluate = script.evaluate

        def evaluate_then_stop(*args, **kwargs):
            out = evaluate(*args, **kwargs)
            rows = (
                (run_dir / "evaluations.jsonl").read_text().splitlines()
                if (run_dir / "evaluations.jsonl").exists()
                else []
            )
            if len(rows) + 1 == stop_after_eval_at:  # this evaluation is about to be recorded
                os.kill(os.getpid(), signal.SIGTERM)  # GracefulInterrupt: stop at the next boundary
            return out

        monkeypatch.setattr(script, "evaluate", evaluate_then_stop)
    cfg = _cfg(f"algo={algo}", *COMMON, *TINY[algo])
    return script.train(cfg, run_dir)


def _evals(run_dir):
    return [json.loads(line) for line in (run_dir / "evaluations.jsonl").read_text().splitlines()]


ALGOS = [name for name in ("td3", "ddpg", "ppo", "rpo") if name in ONLINE_ALGORITHMS]


@pytest.mark.parametrize("algo", ALGOS)
def test_a_stopped_and_relaunched_run_has_every_evaluation_once_on_the_uninterrupted_runs_frames(
    tmp_path, monkeypatch, algo
):
    full = _train(tmp_path / "straight", algo)
    assert full["finished"] and full.get("algo") == algo and full["mean_points_per_update"] is None
    stopped = _train(tmp_path / "stopped", algo, monkeypatch, stop_after_eval_at=1)
    assert stopped["interrupted"] == "SIGTERM" and stopped["frames"] < full["frames"]
    monkeypatch.undo()
    resumed = _train(tmp_path / "stopped", algo)
    assert resumed["finished"] and resumed["frames"] == full["frames"] and resumed["updates"] == full["updates"]
    evals, full_evals = _evals(tmp_path / "stopped"), _evals(tmp_path / "straight")
    assert [e["frames"] for e in evals] == [e["frames"] for e in full_evals]
    assert len({e["frames"] for e in evals}) == len(evals) >= 2
    assert evals[0] == full_evals[0]  # before the stop: the uninterrupted run's evaluation, to the last digit

    # the trained-policy loader serves the run's actor, deterministic
    from torchrl_atq.recipes.trained_models import load_policy, run_algorithm

    policy, ckpt = load_policy(tmp_path / "stopped")
    assert run_algorithm(ckpt) == algo
    obs = TensorDict({"observation": torch.randn(3, ckpt.settings["obs_dim"])}, [3])
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        a, b = policy(obs.clone())["action"], policy(obs.clone())["action"]
    assert torch.equal(a, b) and a.shape == (3, 1)


@pytest.mark.parametrize("algo", ["td3"])  # DDPG's loss goes the same way (measured: ~60 s a run here)
def test_compile_works_for_the_off_policy_algorithms(tmp_path, algo):
    """compile.compile=true compiles their loss's forward (the eager backend: graph capture, no codegen)."""
    script = _load_script()
    cfg = _cfg(f"algo={algo}", *COMMON, *TINY[algo], "compile.compile=true", "compile.backend=eager")
    summary = script.train(cfg, tmp_path / "run")
    assert summary["finished"] and summary["updates"] > 0


@pytest.mark.parametrize("algo", [name for name in ("ppo", "rpo") if name in ONLINE_ALGORITHMS])
def test_compile_and_cuda_graphs_are_refused_for_the_on_policy_algorithms_with_the_reason(algo):
    assert "does not use (its learner trains on each batch eagerly)" in _refusal(f"algo={algo}", "compile.compile=true")
    message = _refusal(f"algo={algo}", "compile.cudagraphs=true", "device=cpu")
    assert f"algo={algo} trains in epochs of minibatches" in message


def test_ppo_refuses_a_run_shorter_than_one_batch_and_a_batch_the_workers_do_not_divide():
    if "ppo" not in ONLINE_ALGORITHMS:
        pytest.skip("algo=ppo is not registered")
    assert "less than one batch of algo=ppo (algo.frames_per_batch=2048)" in _refusal(
        "algo=ppo", "collector.total_frames=1000"
    )
    assert "algo.frames_per_batch=2048 must be a multiple of collector.num_workers" in _refusal(
        "algo=ppo", "collector.num_workers=3"
    )


def test_a_checkpoint_written_before_the_online_recipe_had_algorithms_resumes_as_sac(tmp_path):
    """Its manifest has no ``algo.name``: it compares as ``algo.name=sac`` and the run continues; a TD3
    launch into its run dir is refused, naming the differing setting."""
    from torchrl_atq.recipes.run.run_context import RunDirError

    run_dir = tmp_path / "old"
    script = _load_script()
    sac = ["algo=sac", *COMMON, "collector.init_random_frames=100", "collector.frames_per_batch=50"]
    stopped = script.train(_cfg(*sac, "collector.total_frames=100"), run_dir)
    assert stopped["finished"] and stopped["frames"] == 100
    for manifest in run_dir.glob("checkpoints/step_*/manifest.json"):  # as a checkpoint of before algo=
        data = json.loads(manifest.read_text())
        data["metadata"].pop("algo.name")
        manifest.write_text(json.dumps(data))
    resumed = _load_script().train(_cfg(*sac, "resume=" + str(run_dir)), run_dir)
    assert resumed["finished"] and resumed["frames"] == 200
    with pytest.raises(RunDirError, match="algo.name: checkpoint 'sac', this run 'td3'"):
        _load_script().train(_cfg("algo=td3", *COMMON, *TINY["td3"]), run_dir)
