"""BaseLevelScheduler: eq. 11, batch parsing, errors, and a real TorchRL Trainer hook."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch
from conf_dirs import ONLINE_CONF
from tensordict import TensorDict

from torchrl_atq import ATQSACLoss, BaseLevelScheduler, SobolNormalSampler, base_level_for_return

# (M, beta, R, b): b = min(M-1, floor((M-1) exp(-beta R) + 1/2)), worked by hand
EQ11_TABLE = [
    (10, 0.00015, 0.0, 9),
    (10, 0.00015, 1000.0, 8),  # 9 e^-0.15 = 7.75
    (10, 0.00015, 5000.0, 4),  # 9 e^-0.75 = 4.25
    (10, 0.00015, 9000.0, 2),  # 9 e^-1.35 = 2.33
    (10, 0.00015, 20000.0, 0),  # 9 e^-3 = 0.45 -> floor(0.95) = 0
    (10, 0.00015, -2000.0, 9),  # 9 e^0.3 > 9: capped at M-1
    (10, 0.0003333, 3000.0, 3),  # 9 e^-1.0 = 3.31
    (10, 0.001, 700.0, 4),  # 9 e^-0.7 = 4.47 -> floor(4.97) = 4
    (8, 0.0000667, 4500.0, 5),  # 7 e^-0.30 = 5.19
    (8, 0.0003, 1e12, 0),
    (8, 0.0003, -1e12, 7),  # exp overflow saturates at M-1
    (10, 0.0, 1e6, 9),  # beta = 0: always M-1
    (1, 0.5, 3.0, 0),  # M = 1: only b = 0
]


@pytest.mark.parametrize("M, beta, R, b", EQ11_TABLE)
def test_eq11_table(M, beta, R, b):
    assert base_level_for_return(R, M, beta) == b
    assert BaseLevelScheduler(beta=beta, max_level=M).base_level_for(R) == b
    if abs(beta * R) < 700:
        assert b == min(M - 1, math.floor((M - 1) * math.exp(-beta * R) + 0.5))


def _batch(dones, rewards, shape):
    return TensorDict(
        {
            ("next", "done"): torch.tensor(dones).reshape(*shape, 1),
            ("next", "episode_reward"): torch.tensor(rewards, dtype=torch.float32).reshape(*shape, 1),
        },
        batch_size=shape,
    )


def test_update_sets_sampler_and_ignores_batches_without_episodes():
    sampler = SobolNormalSampler(dim=2, max_level=10)
    sched = BaseLevelScheduler(sampler, beta=0.00015)
    assert sched.base_level == sampler.base_level == 9
    out = sched.update(_batch([False, False, False], [1e4, 2e4, 3e4], (3,)))
    assert out == {"base_level": 9} and sched.last_return is None and sched.num_returns == 0
    sched.update(_batch([False, True, False, True], [0.0, 1000.0, 3.0, 5000.0], (4,)))
    assert sched.last_return == 5000.0 and sampler.base_level == 4
    sched.observe(20000.0)
    assert sampler.base_level == 0


def test_latest_episode_across_envs():
    # batch [envs=2, time=4]: env 0 finishes at t=3 (R=9000), env 1 at t=1 (R=0):
    # the latest is env 0's
    sched = BaseLevelScheduler(beta=0.00015, max_level=10)
    b = _batch([[False, False, False, True], [False, True, False, False]], [[0, 0, 0, 9000.0], [0, 0.0, 0, 0]], (2, 4))
    assert sched.latest_return(b) == 9000.0
    # two envs finishing at the same latest step: their mean
    b = _batch([[False, True], [False, True]], [[0, 1000.0], [0, 3000.0]], (2, 2))
    assert sched.latest_return(b) == 2000.0


def test_loss_as_target_and_state_roundtrip(actor, qvalue):
    loss = ATQSACLoss(actor, qvalue, max_level=6)
    sched = BaseLevelScheduler(loss, beta=0.001)
    assert sched.sampler is loss.sampler
    sched.observe(1000.0)  # 5 e^-1 = 1.84 -> 2
    assert loss.sampler.base_level == 2
    other = BaseLevelScheduler(SobolNormalSampler(dim=2, max_level=6), beta=0.001)
    other.load_state_dict(sched.state_dict())
    assert other.base_level == 2 and other.sampler.base_level == 2 and other.last_return == 1000.0
    with pytest.raises(ValueError, match="max_level"):
        BaseLevelScheduler(beta=0.001, max_level=5).load_state_dict(sched.state_dict())
    with pytest.raises(ValueError, match="beta"):
        BaseLevelScheduler(beta=0.002, max_level=6).load_state_dict(sched.state_dict())


@pytest.mark.parametrize("bad", [float("nan"), float("inf"), -float("inf")])
def test_non_finite_returns_raise(bad):
    sched = BaseLevelScheduler(beta=0.001, max_level=6)
    with pytest.raises(ValueError, match="finite"):
        sched.observe(bad)
    with pytest.raises(ValueError, match="NaN/inf"):
        sched.update(_batch([True], [bad], (1,)))


def test_bad_construction():
    with pytest.raises(ValueError, match="beta"):
        BaseLevelScheduler(beta=-1.0, max_level=5)
    with pytest.raises(ValueError, match="max_level is required"):
        BaseLevelScheduler(beta=0.1)
    with pytest.raises(ValueError, match="differs"):
        BaseLevelScheduler(SobolNormalSampler(max_level=5), beta=0.1, max_level=6)
    with pytest.raises(TypeError, match="neither a base_level nor a sampler"):
        BaseLevelScheduler(object(), beta=0.1, max_level=5)
    with pytest.raises(KeyError, match="RewardSum"):
        BaseLevelScheduler(beta=0.1, max_level=5).update(
            TensorDict({("next", "done"): torch.ones(2, 1, dtype=torch.bool)}, [2])
        )


def test_trainer_hook_on_real_env(tmp_path):
    """Register the scheduler on a real TorchRL Trainer collecting from InvertedPendulum-v5."""
    pytest.importorskip("mujoco")
    from conftest import make_actor, make_qvalue
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.envs import Compose, DoubleToFloat, GymEnv, InitTracker, RewardSum, StepCounter, TransformedEnv
    from torchrl.objectives import SoftUpdate
    from torchrl.trainers import Trainer
    from torchrl.trainers.trainers import ReplayBufferTrainer

    torch.manual_seed(0)
    env = TransformedEnv(
        GymEnv("InvertedPendulum-v5"), Compose(InitTracker(), StepCounter(), DoubleToFloat(), RewardSum())
    )
    env.set_seed(0)
    actor = make_actor(obs_dim=4, act_dim=1, low=-3.0, high=3.0)
    loss = ATQSACLoss(actor, make_qvalue(obs_dim=4, act_dim=1), max_level=5)
    sched = BaseLevelScheduler(loss, beta=0.05)  # returns of ~5-10 steps move b visibly
    collector = Collector(env, actor, frames_per_batch=32, total_frames=160)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=16)
    trainer = Trainer(
        collector=collector,
        total_frames=160,
        frame_skip=1,
        optim_steps_per_batch=2,
        loss_module=loss,
        optimizer=torch.optim.Adam(loss.parameters(), lr=1e-3),
        target_net_updater=SoftUpdate(loss, eps=0.99),
        progress_bar=False,
        save_trainer_file=tmp_path / "trainer.pt",
        log_interval=10**9,
    )
    ReplayBufferTrainer(rb, batch_size=16).register(trainer)
    seen = []
    trainer.register_op("post_steps", lambda: seen.append(loss.sampler.base_level))
    sched.register(trainer)
    trainer.train()
    assert sched.num_returns >= 5  # random policy: several short episodes per batch
    expected = sched.base_level_for(sched.last_return)
    assert loss.sampler.base_level == sched.base_level == expected < 4
    assert len(seen) == 5 and seen[-1] == expected
    # registered as a trainer module: saved and restored with the trainer's checkpoints
    assert trainer._modules["base_level_scheduler"] is sched
    saved = torch.load(tmp_path / "trainer.pt", weights_only=False)
    assert saved["base_level_scheduler"]["base_level"] == expected
    assert saved["base_level_scheduler"]["num_returns"] == sched.num_returns


# (M, beta, R_ref, R, b): b = min(M-1, floor((M-1) exp(-beta (R - R_ref)) + 1/2)), worked by hand
RETURN_REFERENCE_TABLE = [
    (4, 0.0007, -1600.0, -1700.0, 3),  # below the reference: capped at M-1
    (4, 0.0007, -1600.0, -1500.0, 3),  # 3 e^-0.07 = 2.80 -> floor(3.30) = 3
    (4, 0.0007, -1600.0, -1000.0, 2),  # 3 e^-0.42 = 1.97 -> 2
    (4, 0.0007, -1600.0, -500.0, 1),  # 3 e^-0.77 = 1.39 -> 1
    (4, 0.0007, -1600.0, -200.0, 1),  # 3 e^-0.98 = 1.13 -> 1
    (4, 0.0007, -1600.0, 1000.0, 0),  # 3 e^-1.82 = 0.49 -> floor(0.99) = 0
    (10, 0.00015, 1000.0, 6000.0, 4),  # a positive reference: as R = 5000 with R_ref = 0
    (10, 0.00015, 1000.0, 1000.0, 9),
]


@pytest.mark.parametrize("M, beta, ref, R, b", RETURN_REFERENCE_TABLE)
def test_return_reference_table(M, beta, ref, R, b):
    assert base_level_for_return(R, M, beta, ref) == b
    sched = BaseLevelScheduler(beta=beta, max_level=M, return_reference=ref)
    assert sched.base_level_for(R) == b and sched.observe(R) == b and sched.base_level == b
    # the paper's eq. 11 on the shifted return
    assert base_level_for_return(R - ref, M, beta) == b
    assert b == min(M - 1, math.floor((M - 1) * math.exp(-beta * (R - ref)) + 0.5))


def test_return_reference_default_is_the_paper():
    sched = BaseLevelScheduler(beta=0.00015, max_level=10)
    assert sched.return_reference == 0.0
    assert [sched.base_level_for(R) for _, _, R, _ in EQ11_TABLE[:6]] == [9, 8, 4, 2, 0, 9]
    # negative returns keep b = M - 1 without a reference, whatever beta
    assert {base_level_for_return(R, 4, 0.0007) for R in (-1500.0, -1000.0, -200.0, -1.0)} == {3}


def test_return_reference_moves_b_on_a_rising_negative_return():
    sampler = SobolNormalSampler(dim=1, max_level=4)
    sched = BaseLevelScheduler(sampler, beta=0.0007, return_reference=-1600.0)
    levels = [sched.observe(R) for R in range(-1500, -150, 50)]
    assert levels[0] == 3 and levels[-1] == 1 and sampler.base_level == 1
    assert all(a >= b for a, b in zip(levels, levels[1:], strict=False))  # non-increasing as the return rises
    assert set(levels) == {1, 2, 3}


@pytest.mark.parametrize(
    "bad, err",
    [
        (float("nan"), ValueError),
        (float("inf"), ValueError),
        (-float("inf"), ValueError),
        ("-1600", TypeError),
        (None, TypeError),
        (True, TypeError),
        ([1.0], TypeError),
    ],
)
def test_return_reference_must_be_a_finite_number(bad, err):
    with pytest.raises(err, match="return_reference must be a finite"):
        BaseLevelScheduler(beta=0.001, max_level=4, return_reference=bad)


def test_return_reference_accepts_ints_and_numpy():
    np = pytest.importorskip("numpy")
    assert BaseLevelScheduler(beta=0.001, max_level=4, return_reference=-1600).return_reference == -1600.0
    ref = BaseLevelScheduler(beta=0.001, max_level=4, return_reference=np.float32(-2.5)).return_reference
    assert ref == -2.5 and type(ref) is float


def test_return_reference_checkpoint():
    sched = BaseLevelScheduler(beta=0.0007, max_level=4, return_reference=-1600.0)
    sched.observe(-500.0)
    state = sched.state_dict()
    assert state["return_reference"] == -1600.0
    other = BaseLevelScheduler(beta=0.0007, max_level=4, return_reference=-1600.0)
    other.load_state_dict(state)
    assert other.base_level == 1 and other.last_return == -500.0 and other.num_returns == 1
    for ref in (0.0, -1500.0):
        with pytest.raises(ValueError, match="return_reference=-1600.0, this one"):
            BaseLevelScheduler(beta=0.0007, max_level=4, return_reference=ref).load_state_dict(state)
    # a state saved before return_reference existed was the paper's eq. 11 (R_ref = 0)
    old = {
        k: v for k, v in BaseLevelScheduler(beta=0.0007, max_level=4).state_dict().items() if k != "return_reference"
    }
    BaseLevelScheduler(beta=0.0007, max_level=4).load_state_dict(old)
    with pytest.raises(ValueError, match="return_reference=0.0, this one -1600.0"):
        BaseLevelScheduler(beta=0.0007, max_level=4, return_reference=-1600.0).load_state_dict(old)


# ------------------------------------------------------------------ the online recipe's estimator.return_reference
def _online_cfg(overrides):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ONLINE_CONF), version_base="1.3"):
        return compose("online", overrides=list(overrides))


def test_recipe_config_return_reference():
    from torchrl_atq.recipes.config import ConfigError, check_online_config

    assert _online_cfg([]).estimator.return_reference == 0.0  # the paper's tasks: eq. 11 as written
    pendulum = _online_cfg(["env=pendulum"])
    assert (pendulum.estimator.return_reference, pendulum.estimator.beta) == (-1600.0, 0.0007)
    check_online_config(pendulum)
    check_online_config(_online_cfg(["experiment=quickstart", "estimator.return_reference=-2000"]))
    for bad in ("nan", "inf", "low"):
        with pytest.raises(ConfigError, match="estimator.return_reference must be a finite number, got"):
            check_online_config(_online_cfg([f"estimator.return_reference={bad}"]))


@pytest.mark.slow
def test_online_recipe_builds_the_scheduler_with_the_reference(tmp_path):
    """A 200-frame Pendulum-v1 run: the checkpointed scheduler carries R_ref and b follows it."""
    import importlib.util

    script_path = Path(__file__).resolve().parents[1] / "sota_scripts" / "atq_sac_online.py"
    spec = importlib.util.spec_from_file_location("atq_sac_online_sched", script_path)
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    # a random policy's return is about -1200; measured from R_ref = -10000, eq. 11 gives b = 0
    # (3 exp(-0.0007 * 8800) = 0.006), where R_ref = 0 would keep b = M - 1 = 3
    cfg = _online_cfg(
        [
            "env=pendulum",
            "estimator=atq",
            "estimator.return_reference=-10000",
            "collector.total_frames=200",
            "collector.init_random_frames=100",
            "collector.frames_per_batch=50",
            "optim.batch_size=16",
            "network.num_cells=16",
            "eval.interval_frames=0",
            "eval.episodes=1",
            "checkpoint.interval_frames=0",
            "logger.log_interval_frames=50",
            "progress_bar=false",
            "replay_buffer.size=1000",
        ]
    )
    summary = script.train(cfg, tmp_path / "run")
    assert summary["episodes"] == 1
    state = torch.load(Path(summary["checkpoint"]) / "state.pt", weights_only=True)
    sched = state["scheduler"]
    assert sched["return_reference"] == -10000.0 and sched["num_returns"] == 1
    assert -2000 < sched["last_return"] < 0
    assert sched["base_level"] == base_level_for_return(sched["last_return"], 4, 0.0007, -10000.0) == 0
    assert state["loss"]["sampler._extra_state"]["base_level"] == 0
