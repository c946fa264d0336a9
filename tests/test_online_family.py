"""The online recipe's ``loss=sac|crossq|tqc`` (conf/online/loss/*.yaml): published settings, the models and
losses they build, CrossQ's policy delay in the one update step, refusals, and short real runs of every
new combination (CrossQ and TQC x ATQ and SAC's one-sample term), with an exact resume across CrossQ's
delayed actor updates."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest
import torch
from conf_dirs import ONLINE_CONF
from hydra import compose, initialize_config_dir
from torchrl.data import Bounded
from torchrl.modules import BatchRenorm1d

from torchrl_atq import ATQCrossQLoss, ATQSACLoss, ATQTQCLoss
from torchrl_atq.recipes.config import ConfigError, check_online_config
from torchrl_atq.recipes.factories import make_loss_module, make_models, make_scheduler, make_update
from torchrl_atq.recipes.training.update import SACUpdate

ROOT = Path(__file__).resolve().parents[1]
SPECS = {"obs_dim": 3, "action_dim": 1, "action_spec": Bounded(-2 * torch.ones(1), 2 * torch.ones(1), (1,))}
TINY = [
    "env=pendulum",
    "collector.total_frames=300",
    "collector.init_random_frames=100",
    "collector.frames_per_batch=50",
    "replay_buffer.size=10000",
    "optim.batch_size=16",
    "network.num_cells=16",
    "loss.critic_num_cells=16",
    "eval.interval_frames=100",
    "eval.episodes=1",
    "checkpoint.interval_frames=100",
    "logger.log_interval_frames=50",
    "progress_bar=false",
    "estimator.max_level=4",
]


def _cfg(*overrides):
    with initialize_config_dir(config_dir=str(ONLINE_CONF), version_base="1.3"):
        return compose("online", overrides=list(overrides))


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("atq_sac_online_family", ROOT / "sota_scripts" / "atq_sac_online.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_loss_groups_carry_the_published_settings():
    sac = _cfg()
    assert sac.loss.name == "sac" and sac.loss.policy_delay == 1 and list(sac.optim.adam_betas) == [0.9, 0.999]
    crossq = _cfg("loss=crossq")
    assert (crossq.loss.critic_num_cells, crossq.loss.batch_renorm_momentum, crossq.loss.policy_delay) == (
        2048,
        0.01,
        3,
    )
    assert (crossq.optim.lr, list(crossq.optim.adam_betas), crossq.network.num_cells) == (1e-3, [0.5, 0.999], 256)
    tqc = _cfg("loss=tqc")
    assert (tqc.loss.num_quantiles, tqc.loss.top_quantiles_to_drop_per_net, tqc.network.num_qvalue_nets) == (25, 2, 5)
    for name in ("sac", "crossq", "tqc"):
        check_online_config(_cfg(f"loss={name}"))
    quick = _cfg("loss=crossq", "experiment=quickstart")  # a preset still overrides the loss's defaults
    assert (
        quick.loss.name == "crossq"
        and quick.collector.total_frames == _cfg("experiment=quickstart").collector.total_frames
    )


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["loss.name=td3"], "loss.name must be one of 'sac', 'crossq', 'tqc', got 'td3'"),
        (["loss.policy_delay=2"], "loss.policy_delay=2 is CrossQ's setting"),
        (["loss=crossq", "loss.policy_delay=0"], "loss.policy_delay must be an integer >= 1"),
        (["loss=crossq", "loss.batch_renorm_momentum=0"], "loss.batch_renorm_momentum must be a finite number > 0"),
        (["loss=tqc", "loss.top_quantiles_to_drop_per_net=25"], "drops every quantile of a critic"),
        (["optim.adam_betas=[0.9,1.5]"], "optim.adam_betas must be two numbers in [0, 1)"),
        (["loss=crossq", "estimator=sac", "compile.cudagraphs=true"], "loss.policy_delay=3 alternates critic-only"),
    ],
)
def test_bad_loss_settings_are_refused_with_what_is_accepted(overrides, message):
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(")", r"\)").replace("[", r"\[")):
        check_online_config(_cfg(*overrides))


@pytest.mark.parametrize("estimator", ["atq", "sac"])
@pytest.mark.parametrize(
    "name, cls, groups, targets", [("crossq", ATQCrossQLoss, 3, False), ("tqc", ATQTQCLoss, 3, True)]
)
def test_factories_build_the_loss_its_critics_and_its_update(name, cls, groups, targets, estimator):
    cfg = _cfg(f"loss={name}", f"estimator={estimator}", "network.num_cells=16", "loss.critic_num_cells=32")
    actor, qvalue = make_models(cfg, SPECS)
    loss = make_loss_module(cfg, actor, qvalue)
    assert type(loss) is cls and loss.estimator == estimator
    update = make_update(cfg, loss)
    assert len(update.optimizer.param_groups) == groups and (update.target_updater is not None) == targets
    assert update.optimizer.param_groups[0]["betas"] == tuple(cfg.optim.adam_betas)
    norms = [m for m in qvalue.modules() if isinstance(m, BatchRenorm1d)]
    if name == "crossq":  # BatchRenorm after each hidden layer of the 32-unit critics, momentum 0.01
        assert len(norms) == cfg.network.depth and all(m.momentum == 0.01 for m in norms)
        assert update.policy_delay == 3 and cfg.optim.lr == 1e-3
    else:  # 25 quantiles per critic, 5 critics
        assert not norms and qvalue.module[-1].out_features == 25 and loss.num_qvalue_nets == 5
    assert (make_scheduler(cfg, loss) is not None) == (estimator == "atq")  # eq. 11 drives every ATQ loss


def test_policy_delay_updates_the_actor_every_third_update():
    cfg = _cfg("loss=crossq", "network.num_cells=8", "loss.critic_num_cells=8", "estimator.base_level=1")
    actor, qvalue = make_models(cfg, SPECS)
    loss = make_loss_module(cfg, actor, qvalue)
    update = make_update(cfg, loss)
    g = torch.Generator().manual_seed(0)
    batch = _batch(16, g)
    actor_changed, critic_changed, draws = [], [], []
    for _ in range(7):
        a0 = [p.detach().clone() for p in update.actor_params]
        c0 = [p.detach().clone() for p in update.critic_params]
        n0 = loss.sampler.num_draws
        out = update(batch)
        actor_changed.append(any(not torch.equal(p, q) for p, q in zip(update.actor_params, a0, strict=True)))
        critic_changed.append(any(not torch.equal(p, q) for p, q in zip(update.critic_params, c0, strict=True)))
        draws.append(loss.sampler.num_draws - n0)
        assert "loss_qvalue" in out.keys()
    assert actor_changed == [True, False, False, True, False, False, True]
    assert draws == [1, 0, 0, 1, 0, 0, 1]  # no shared points are drawn on critic-only updates
    assert all(critic_changed)
    assert update.state_dict()["num_updates"] == 7  # the phase of the delay is checkpointed
    with pytest.raises(ValueError, match="ATQSACLoss has no qvalue_loss method"):
        sac_actor, sac_q = make_models(_cfg("network.num_cells=8"), SPECS)
        SACUpdate(make_loss_module(_cfg(), sac_actor, sac_q), policy_delay=3)
    assert isinstance(make_loss_module(_cfg(), *make_models(_cfg("network.num_cells=8"), SPECS)), ATQSACLoss)


def _batch(n, g):
    from tensordict import TensorDict

    return TensorDict(
        {
            "observation": torch.randn(n, 3, generator=g),
            "action": torch.rand(n, 1, generator=g) * 4 - 2,
            "next": {
                "observation": torch.randn(n, 3, generator=g),
                "reward": torch.randn(n, 1, generator=g),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )


#: Pendulum-v1's lowest reward per step: -(angle^2 + 0.1 speed^2 + 0.001 torque^2) at angle pi, speed 8, torque 2
PENDULUM_MIN_REWARD = -(math.pi**2 + 0.1 * 8.0**2 + 0.001 * 2.0**2)


def _replay_eval_episode(cfg, state_path, episode):
    """The return of the ``episode``-th (1-based) evaluation episode, replayed outside the recipe: the
    checkpointed actor, run deterministically in a plain Gymnasium Pendulum seeded as the recipe's
    evaluation env (one reset with seed + 10_000, then one unseeded reset per episode), float32 rewards."""
    import gymnasium as gym
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    actor, qvalue = make_models(cfg, SPECS)
    loss = make_loss_module(cfg, actor, qvalue)
    loss.load_state_dict(torch.load(state_path, weights_only=True)["loss"])
    env = gym.make("Pendulum-v1")
    env.reset(seed=cfg.seed + 10_000)
    for _ in range(episode):
        obs, _ = env.reset()
    rewards, done = [], False
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        while not done:
            td = TensorDict({"observation": torch.as_tensor(obs, dtype=torch.float32)})
            obs, reward, terminated, truncated, _ = env.step(actor(td)["action"].numpy())
            rewards.append(reward)
            done = terminated or truncated
    env.close()
    return float(torch.tensor(rewards, dtype=torch.float32).sum()), len(rewards)


@pytest.mark.slow
@pytest.mark.parametrize("estimator", ["atq", "sac"])
@pytest.mark.parametrize("name", ["crossq", "tqc"])
def test_short_real_run_of_every_new_combination(script, tmp_path, name, estimator):
    """Each combination trains end to end: the frames and updates asked for, one evaluation per 100 frames
    of a full 200-step Pendulum episode, and the evaluations recorded are the trained policies' own: those
    at 200 and 300 frames are replayed from the checkpoints written with them and give the same returns."""
    cfg = _cfg(*TINY, f"loss={name}", f"estimator={estimator}")
    summary = script.train(cfg, tmp_path)
    assert summary["finished"] and summary["frames"] == 300 and summary["updates"] == 250
    rows = [json.loads(line) for line in (tmp_path / "evaluations.jsonl").read_text().splitlines()]
    assert [row["frames"] for row in rows] == [100, 200, 300]
    assert all(row["length"] == 200 and row["return_std"] == 0 for row in rows)  # one episode, Pendulum's limit
    assert all(200 * PENDULUM_MIN_REWARD <= row["return"] <= 0 for row in rows)
    assert summary["best_eval"] == max(row["return"] for row in rows)
    for episode in (2, 3):  # the checkpoints kept (checkpoint.keep=2), written after those evaluations
        row = rows[episode - 1]
        state = tmp_path / "checkpoints" / f"step_{row['frames']:012d}" / "state.pt"
        assert state.is_file()
        assert _replay_eval_episode(cfg, state, episode) == (row["return"], 200)
    points = summary["mean_points_per_update"]
    assert points == 1.0 if estimator == "sac" else points > 1.0  # SAC's one sample, ATQ's shared points


@pytest.mark.slow
def test_crossq_resume_keeps_the_phase_of_the_delayed_actor_updates(script, tmp_path):
    # 100 frames (50 updates: the next actor update is the 51st), then a resume to 300 frames (250
    # updates). The online recipe reseeds its collector at a resume (seed + frames), so the resumed run
    # is not the straight run's twin; what must carry over is the update counter that phases the delay.
    overrides = [*TINY, "loss=crossq", "eval.interval_frames=0", "checkpoint.keep=5"]
    first = script.train(_cfg(*overrides, "collector.total_frames=100"), tmp_path / "run")
    assert first["updates"] == 50
    resumed = script.train(_cfg(*overrides, f"resume={tmp_path / 'run'}"), tmp_path / "unused")
    assert resumed["updates"] == 250
    mid = torch.load(tmp_path / "run" / "checkpoints" / "step_000000000100" / "state.pt", weights_only=True)
    end = torch.load(tmp_path / "run" / "checkpoints" / "step_000000000300" / "state.pt", weights_only=True)
    assert mid["update"]["num_updates"] == 50 and end["update"]["num_updates"] == 250
    # actor updates (one point set each) at updates 0, 3, ..., 48 before and 51, ..., 249 after the resume
    assert mid["loss"]["sampler._extra_state"]["num_draws"] == 17
    assert end["loss"]["sampler._extra_state"]["num_draws"] == 17 + len(range(51, 250, 3)) == 84


@pytest.mark.slow
def test_crossq_study_preset_sweeps_and_aggregates_into_its_own_csv(tmp_path):
    import csv
    import os
    import subprocess
    import sys

    from torchrl_atq.analysis import study

    sweep = tmp_path / "sweep"
    tiny = [
        "seed=0,1",
        "collector.total_frames=300",
        "collector.init_random_frames=200",
        "collector.frames_per_batch=50",
        "replay_buffer.size=1000",
        "eval.interval_frames=100",
        "eval.episodes=1",
        "network.num_cells=16",
        "loss.critic_num_cells=16",
        "optim.batch_size=32",
        "checkpoint.interval_frames=100",
        "logger.log_interval_frames=100",
    ]
    cmd = [sys.executable, "sota_scripts/atq_sac_online.py", "-m", "experiment=cpu_study_crossq", *tiny]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}
    proc = subprocess.run([*cmd, f"hydra.sweep.dir={sweep}"], cwd=ROOT, env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert sorted(p.name for p in sweep.iterdir() if p.is_dir() and not p.name.startswith(".")) == [
        "crossq-atq_seed0",
        "crossq-atq_seed1",
        "crossq-sac_seed0",
        "crossq-sac_seed1",
    ]
    out = tmp_path / "results"
    out.mkdir()
    old = [c for c in study.COLUMNS if c != "loss"]  # a CSV from before the loss column: its rows are SAC's
    with open(out / "crossq_study.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=old)
        w.writeheader()
        w.writerow({c: ("Other-v0" if c == "env" else "0") for c in old})
    agg = study.aggregate([sweep], out, reps=200, seed=0, csv_name="crossq_study.csv")
    with open(out / "crossq_study.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["loss"] for r in rows if r["env"] == "Other-v0"] == ["sac"]
    mine = [r for r in rows if r["env"] == "HalfCheetah-v5"]
    assert sorted((r["loss"], r["arm"], r["seed"]) for r in mine) == [
        ("crossq", "crossq", "0"),
        ("crossq", "crossq", "1"),
        ("crossq", "crossq-atq", "0"),
        ("crossq", "crossq-atq", "1"),
    ]
    assert set(agg["improvement"]) == {"crossq-atq>crossq"}
    assert (out / "crossq_study_HalfCheetah_v5" / "summary.md").is_file()
    assert not (out / "cpu_study.csv").exists()  # the online study's CSV is left alone
