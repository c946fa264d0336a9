"""The one update step (torchrl_atq.recipes.training.update.SACUpdate) and that every script trains through it."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch
from conf_dirs import OFFLINE_CONF, ONLINE_CONF
from conftest import make_actor, make_batch, make_qvalue
from hydra import compose, initialize_config_dir
from torchrl.objectives import SoftUpdate

from torchrl_atq import ATQSACLoss, SobolNormalSampler
from torchrl_atq.recipes.config import check_online_config
from torchrl_atq.recipes.training.update import SACUpdate

ROOT = Path(__file__).resolve().parents[1]


def _loss(estimator="qmc", **kwargs):
    torch.manual_seed(0)
    actor = make_actor()
    torch.manual_seed(1)
    qvalue = make_qvalue()
    sampler = SobolNormalSampler(
        estimator=estimator, max_level=4, base_level=3, generator=torch.Generator().manual_seed(2)
    )
    loss = ATQSACLoss(actor, qvalue, sampler=sampler, num_qvalue_nets=2, **kwargs)
    loss.make_value_estimator(gamma=0.99)
    return loss


def _params(loss):
    return torch.cat(
        [p.detach().flatten() for p in loss.parameters()]
        + [b.detach().flatten() for b in loss.buffers() if b.is_floating_point()]
    )


def _reference_update(loss, batch, lr, alpha_lr, max_grad_norm):
    """What the online recipe did before SACUpdate: three Adams, clipping per group, SoftUpdate."""
    actor_p = list(loss.actor_network_params.values(True, True))
    critic_p = list(loss.qvalue_network_params.values(True, True))
    opts = [
        torch.optim.Adam(actor_p, lr=lr, foreach=False),
        torch.optim.Adam(critic_p, lr=lr, foreach=False),
        torch.optim.Adam([loss.log_alpha], lr=alpha_lr, foreach=False),
    ]
    updater = SoftUpdate(loss, eps=0.99)

    def step():
        out = loss(batch)
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        for params in (actor_p, critic_p):
            torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
        for opt in opts:
            opt.step()
            opt.zero_grad(set_to_none=True)
        updater.step()

    return step


@pytest.mark.parametrize("estimator", ["sac", "qmc"])
def test_same_trajectory_as_three_optimizers(estimator):
    batch = make_batch((16,))
    a, b = _loss(estimator), _loss(estimator)
    reference = _reference_update(a, batch, lr=1e-2, alpha_lr=3e-2, max_grad_norm=0.5)
    update = SACUpdate(b, lr=1e-2, alpha_lr=3e-2, max_grad_norm=0.5, target_update_polyak=0.99, adam="for_loop")
    for seed in range(3):
        torch.manual_seed(seed)
        reference()
        torch.manual_seed(seed)
        update(batch)
    assert torch.equal(_params(a), _params(b))  # per-parameter Adam: one optimizer or three, the same numbers
    assert update.num_updates == 3


def test_fused_and_foreach_adam_agree_with_the_loop():
    batch = make_batch((16,))
    finals = []
    for adam in ("for_loop", "foreach", "fused"):
        loss = _loss()
        update = SACUpdate(loss, lr=1e-2, adam=adam)
        for seed in range(3):
            torch.manual_seed(seed)
            update(batch)
        finals.append(_params(loss))
    torch.testing.assert_close(finals[1], finals[0], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(finals[2], finals[0], rtol=1e-5, atol=1e-6)


def test_clipping_is_per_group_and_state_round_trips():
    batch = make_batch((16,))
    loss = _loss()
    update = SACUpdate(loss, lr=1e-3, max_grad_norm=1e-3)
    update(batch)
    for params in (update.actor_params, update.critic_params):
        norm = torch.linalg.vector_norm(torch.stack([p.grad.norm() for p in params]))
        assert norm <= 1e-3 * (1 + 1e-5)
    assert [g["name"] for g in update.optimizer.param_groups] == ["actor", "critic", "alpha"]
    other = SACUpdate(_loss(), lr=1e-3)
    other.load_state_dict(update.state_dict())
    assert other.optimizer.state_dict()["state"][0]["step"] == 1


def test_bad_arguments():
    loss = _loss()
    with pytest.raises(ValueError, match="adam must be one of 'fused', 'foreach', 'for_loop'"):
        SACUpdate(loss, adam="sgd")
    with pytest.raises(ValueError, match="alpha_lr must be > 0"):
        SACUpdate(loss, alpha_lr=-1.0)
    with pytest.raises(ValueError, match="max_grad_norm must be None or > 0"):
        SACUpdate(loss, max_grad_norm=0.0)


def test_recipe_config_checks_the_precision_keys():
    with initialize_config_dir(config_dir=str(ONLINE_CONF), version_base="1.3"):
        cfg = compose("online", overrides=["loss.actor_critic_dtype=int8", "loss.actor_chunk_rows=0"])
    with pytest.raises(ValueError) as err:
        check_online_config(cfg)
    assert "loss.actor_critic_dtype" in str(err.value) and "bfloat16" in str(err.value)
    assert "loss.actor_chunk_rows" in str(err.value)


def test_every_script_trains_through_the_one_update_step():
    """No script or benchmark builds its own optimizer + backward loop (the plain-PyTorch reference
    SAC and the bare-SACLoss row of the cost benchmark, and the plain loop of the loop-cost benchmark, are
    the deliberate exceptions)."""
    allowed = {"benchmarks/update_cost.py": {"PlainSAC", "sacloss_step"}, "benchmarks/loop_cost.py": {"run_plain"}}
    # a bare TorchRL SACLoss loop with no project code, kept as the reference the recipe is checked against
    references = {"benchmarks/reference_sac_loop.py"}
    offenders = []
    for path in sorted([*ROOT.glob("sota_scripts/*.py"), *ROOT.glob("benchmarks/*.py")]):
        text = path.read_text()
        rel = str(path.relative_to(ROOT))
        if rel in references or re.search(r"torch\.optim\.|\bAdam\(", text) is None:
            continue
        if rel in allowed:
            # each optimizer is inside one of the allowed reference implementations
            blocks = re.split(r"\n(?=class |def )", text)
            for block in blocks:
                if re.search(r"torch\.optim\.", block):
                    name = re.match(r"(?:class|def) (\w+)", block)
                    if name is None or name.group(1) not in allowed[rel]:
                        offenders.append(rel)
            continue
        offenders.append(rel)
    assert not offenders, f"build optimizers through torchrl_atq.recipes.training.update.SACUpdate instead: {offenders}"


def _script(name):
    import importlib.util

    spec = importlib.util.spec_from_file_location(f"{name}_update_step", ROOT / "sota_scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_both_recipes_train_through_the_one_update_step(tmp_path, monkeypatch):
    """A tiny real run of each recipe: every gradient update is a SACUpdate call, one per update the run
    reports, and every optimizer step the run takes is the one Adam step inside such a call."""
    calls = {"update": 0, "step_inside": 0, "step_outside": 0}
    inside = []
    update_call, adam_step = SACUpdate.__call__, torch.optim.Adam.step

    def counting_update(self, batch):
        calls["update"] += 1
        inside.append(True)
        try:
            return update_call(self, batch)
        finally:
            inside.pop()

    def counting_step(self, *args, **kwargs):
        calls["step_inside" if inside else "step_outside"] += 1
        return adam_step(self, *args, **kwargs)

    monkeypatch.setattr(SACUpdate, "__call__", counting_update)
    monkeypatch.setattr(torch.optim.Adam, "step", counting_step)
    online, offline, make_dataset = (_script(n) for n in ("atq_sac_online", "atq_sac_offline", "make_dataset"))
    with initialize_config_dir(config_dir=str(ONLINE_CONF), version_base="1.3"):
        online_cfg = compose(
            "online",
            overrides=[
                "env=pendulum",
                *("collector.total_frames=150", "collector.init_random_frames=100", "collector.frames_per_batch=50"),
                *("optim.batch_size=16", "network.num_cells=16", "estimator.max_level=3", "eval.episodes=1"),
                *("eval.interval_frames=0", "checkpoint.interval_frames=0", "progress_bar=false"),
            ],
        )
    data = tmp_path / "data.hdf5"
    make_dataset.main(["random", "--env", "HalfCheetah-v5", "--steps", "300", "--out", str(data), "--seed", "1"])
    with initialize_config_dir(config_dir=str(OFFLINE_CONF), version_base="1.3"):
        offline_cfg = compose(
            "offline",
            overrides=[
                "dataset=local_halfcheetah_medium",
                *(f"dataset.path={data}", "optim.num_updates=20", "optim.batch_size=16", "network.num_cells=16"),
                *("dataset.num_qvalue_nets=2", "dataset.max_level=3", "eval.episodes=1", "eval.final_episodes=1"),
                *("eval.max_steps=10", "eval.interval_updates=10", "checkpoint.interval_updates=0"),
                "progress_bar=false",
            ],
        )
    summary = online.train(online_cfg, tmp_path / "online")
    assert summary["updates"] == 100  # 50 per 50-frame batch from the 100th frame on (utd_ratio 1)
    assert calls == {"update": 100, "step_inside": 100, "step_outside": 0}
    summary = offline.train(offline_cfg, tmp_path / "offline")
    assert summary["updates"] == 20
    assert calls == {"update": 120, "step_inside": 120, "step_outside": 0}


def test_a_resume_cannot_change_the_actor_term_precision():
    """loss.actor_critic_dtype changes what is trained, so it is part of the resume check; how the
    critics are called and chunked is not (same values)."""
    from torchrl_atq.recipes.config import resume_metadata

    with initialize_config_dir(config_dir=str(ONLINE_CONF), version_base="1.3"):
        cfg = compose("online", overrides=["loss.actor_critic_dtype=bfloat16", "loss.actor_chunk_rows=1024"])
    meta = resume_metadata(cfg, {"obs_dim": 3, "action_dim": 1})
    assert meta["loss.actor_critic_dtype"] == "bfloat16"
    assert "loss.actor_chunk_rows" not in meta and "loss.actor_critic_call" not in meta


@pytest.mark.parametrize(
    "scope, backend",
    # the loss scope with inductor's real CPU code generation (~35 s of compiling here); the whole-update
    # scope with dynamo's capture only (the eager backend), which is what breaks when the step changes
    [("loss", "inductor"), ("update", "eager")],
)
def test_compiled_update_follows_the_eager_one(scope, backend):
    batch = make_batch((16,))
    eager, compiled = _loss("sac"), _loss("sac")
    eager_update = SACUpdate(eager, lr=1e-2, max_grad_norm=0.5)
    compiled_update = SACUpdate(
        compiled, lr=1e-2, max_grad_norm=0.5, compile=True, compile_scope=scope, compile_backend=backend
    )
    assert compiled_update.compile_scope == scope
    for seed in range(3):
        torch.manual_seed(seed)
        eager_update(batch)
        torch.manual_seed(seed)
        out = compiled_update(batch)
    assert compiled_update.num_updates == 3 and not out["loss_actor"].requires_grad
    # fused kernels round differently: the eager update's parameters up to float32 rounding
    torch.testing.assert_close(_params(compiled), _params(eager), rtol=1e-5, atol=1e-6)
    assert not torch.equal(_params(compiled), _params(_loss("sac")))  # it trained


def test_bad_compile_arguments():
    with pytest.raises(ValueError, match="compile_scope must be one of 'loss', 'update', got 'step'"):
        SACUpdate(_loss(), compile=True, compile_scope="step")
    with initialize_config_dir(config_dir=str(ONLINE_CONF), version_base="1.3"):
        cfg = compose("online", overrides=["compile.scope=all", "compile.backend=fast", "compile.compile=1"])
    with pytest.raises(ValueError) as err:
        check_online_config(cfg)
    for expected in (
        "compile.scope must be one of 'loss', 'update', got 'all'",
        "compile.backend must be a torch",
        "got 'fast'",
        "compile.compile must be true or false, got 1",
    ):
        assert expected in str(err.value)
    from torchrl_atq.recipes.offline import check_offline_config

    with initialize_config_dir(config_dir=str(OFFLINE_CONF), version_base="1.3"):
        cfg = compose("offline", overrides=["compile.scope=all"])
    with pytest.raises(ValueError, match="compile.scope must be one of 'loss', 'update', got 'all'"):
        check_offline_config(cfg)


def test_compiling_a_shared_point_estimator_warns_and_sac_does_not():
    import warnings

    from torchrl_atq.recipes.factories import make_update

    with initialize_config_dir(config_dir=str(ONLINE_CONF), version_base="1.3"):
        atq = compose("online", overrides=["estimator=atq", "compile.compile=true"])
        sac = compose("online", overrides=["estimator=sac", "compile.compile=true"])
    with pytest.warns(UserWarning, match=r"compiled ATQ / QMC update was never faster than the eager one"):
        update = make_update(atq, _loss("atq"))
    assert update.compile_scope == "loss"
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        assert make_update(sac, _loss("sac")).compile_scope == "loss"


def test_compiled_atq_loss_traces_the_point_count_once_and_follows_the_eager_one():
    """Compiled, the actor term calls the critics one by one (functional calls) and the point count is
    a dynamic size: once a second count has been seen, new counts and base levels do not recompile
    (the vmap over the critics fixed the count in each graph, and past dynamo's recompile limit the
    actor term ran eagerly)."""
    eager, compiled = _loss("atq"), _loss("atq")
    eager_update = SACUpdate(eager, lr=1e-2, max_grad_norm=0.5)
    compiled_update = SACUpdate(compiled, lr=1e-2, max_grad_norm=0.5, compile=True, compile_backend="eager")
    counts = set()

    def both(base_level, updates, seed):
        for loss in (eager, compiled):
            loss.sampler.base_level = base_level
        for i in range(updates):
            torch.manual_seed(seed + i)
            eager_update(make_batch((16,), seed=seed + i))
            torch.manual_seed(seed + i)
            compiled_update(make_batch((16,), seed=seed + i))
            counts.add(compiled.sampler.last_num_evaluated)
            assert compiled.sampler.last_num_evaluated == eager.sampler.last_num_evaluated

    both(3, 3, 0)  # M=4, b=3: 16 points; the first updates build SACLoss's lazy state
    both(2, 6, 10)  # b=2: 4 or 16 points, the second count makes the size dynamic
    seen = set(counts)
    with torch.compiler.set_stance("fail_on_recompile"):
        both(1, 12, 20)  # b=1: 2, 6 or 16 points, without recompiling
    assert counts - seen, f"no new point count was drawn at b=1 ({sorted(counts)})"
    torch.testing.assert_close(_params(compiled), _params(eager), rtol=1e-5, atol=1e-6)
