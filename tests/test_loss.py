"""ATQSACLoss: drop-in behaviour, exact SAC equality, gradient agreement, ensembles, keys, errors."""

from __future__ import annotations

import warnings

import pytest
import torch
from conftest import make_actor, make_batch, make_qvalue
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor
from torchrl.modules.distributions import TruncatedNormal
from torchrl.objectives import SACLoss, SoftUpdate, ValueEstimators

from torchrl_atq import ATQSACLoss, SobolNormalSampler
from torchrl_atq.estimators import ESTIMATORS


def _pair(actor, qvalue, **atq_kwargs):
    """A SACLoss and an ATQSACLoss over the same actor and the same critic parameters."""
    common = {
        k: atq_kwargs.pop(k)
        for k in list(atq_kwargs)
        if k in ("num_qvalue_nets", "deactivate_vmap", "reduction", "alpha_init")
    }
    sac = SACLoss(actor, qvalue, **common)
    atq = ATQSACLoss(actor, qvalue, **common, **atq_kwargs)
    missing, unexpected = atq.load_state_dict(sac.state_dict(), strict=False)
    assert not unexpected and all("sampler" in k for k in missing)
    return sac, atq


@pytest.mark.parametrize("estimator", ESTIMATORS)
@pytest.mark.parametrize("low_high", [(-1.0, 1.0), (-3.0, 3.0)])
def test_shapes_and_backward(estimator, low_high):
    torch.manual_seed(0)
    actor = make_actor(low=low_high[0], high=low_high[1])
    loss = ATQSACLoss(actor, make_qvalue(), estimator=estimator, max_level=5, base_level=2)
    out = loss(make_batch())
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy", "num_points", "base_level", "xi"):
        assert out[key].shape == () and torch.isfinite(out[key])
    assert int(out["num_points"]) == loss.sampler.last_num_evaluated
    # the base level actually used: stochastic_qmc ignores the sampler's nominal b = 2
    assert int(out["base_level"]) == (0 if estimator == "stochastic_qmc" else 2)
    (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
    actor_grads = [p.grad for p in loss.actor_network_params.values(True, True) if p.requires_grad]
    assert all(g is not None and torch.isfinite(g).all() for g in actor_grads)
    assert any(float(g.abs().sum()) > 0 for g in actor_grads)


def test_sac_estimator_is_exactly_sacloss(actor, qvalue, batch):
    sac, atq = _pair(actor, qvalue, estimator="sac")
    torch.manual_seed(123)
    a = sac(batch.clone())
    torch.manual_seed(123)
    b = atq(batch.clone())
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "entropy", "alpha"):
        assert torch.equal(a[key], b[key]), key
    assert int(b["num_points"]) == 1 and int(b["xi"]) == 0


def _actor_grad(loss, batch) -> torch.Tensor:
    params = [p for p in loss.actor_network_params.values(True, True) if p.requires_grad]
    loss_actor, _ = loss.actor_loss(batch)
    grads = torch.autograd.grad(loss_actor, params)
    return torch.cat([g.reshape(-1) for g in grads])


@pytest.mark.parametrize("estimator", ["atq", "qmc", "mc", "atq_mc", "stochastic_qmc"])
def test_actor_gradient_agrees_with_sac_expectation(estimator):
    """Every estimator targets E_x[grad] of SAC's actor loss (same critic, same states).

    The reference is the mean of K independent single-sample SAC gradients, each component
    asymptotically N(mu, var/K). The shared-point estimator is averaged over R draws. Per
    component, z = (mean_sac - mean_est) / sqrt(var_sac/K + var_est/R) is ~N(0, 1); the test requires
    max |z| below the Bonferroni bound for a family-wise level of 1e-3.
    """
    from scipy import stats

    torch.manual_seed(0)
    actor = make_actor(cells=8)
    qvalue = make_qvalue(cells=8)
    sac, est = _pair(actor, qvalue, estimator=estimator, max_level=7, base_level=3)
    batch = make_batch((32,))
    K, R = 600, 60
    g_sac = torch.stack([_actor_grad(sac, batch) for _ in range(K)]).double()
    g_est = torch.stack([_actor_grad(est, batch) for _ in range(R)]).double()
    var = g_sac.var(0) / K + g_est.var(0) / R
    keep = var > 0
    z = (g_sac.mean(0) - g_est.mean(0))[keep] / var[keep].sqrt()
    bound = stats.norm.ppf(1 - 1e-3 / (2 * int(keep.sum())))
    assert float(z.abs().max()) < bound
    if estimator in ("atq", "qmc"):
        # and the shared Sobol' points are far less noisy than one sample per state
        assert float(g_est.var(0).sum()) < float(g_sac.var(0).sum()) / 4


def test_two_level_actor_loss_is_weighted_sum(actor, qvalue, batch):
    # loss = sum_i w_i mean_j (alpha log pi(a_ij|s_j) - min_k Q_k(s_j, a_ij)), checked by hand
    gen = torch.Generator().manual_seed(3)
    sampler = SobolNormalSampler(max_level=5, base_level=1, generator=gen)
    loss = ATQSACLoss(actor, qvalue, sampler=sampler)
    value, meta = loss.actor_loss(batch)
    gen.manual_seed(3)
    sampler_copy = SobolNormalSampler(max_level=5, base_level=1, generator=gen)
    noise, w = sampler_copy.sample(2)
    from torchrl_atq.loss import reparameterize_at

    with loss.actor_network_params.to_module(loss.actor_network):
        dist = loss.actor_network.get_dist(batch)
    acts, logp = reparameterize_at(dist, noise, 1)
    qs = []
    for k in range(2):
        with loss.qvalue_network_params[k].to_module(loss.qvalue_network):
            td = batch.select("observation").expand(noise.shape[0], 16).clone()
            td.set("action", acts)
            qs.append(loss.qvalue_network(td)["state_action_value"].squeeze(-1))
    per_point = (loss._alpha * logp - torch.minimum(*qs)).mean(-1)
    assert torch.allclose(value, (w * per_point).sum(), atol=1e-5)
    assert torch.allclose(meta["log_prob"], (w[:, None] * logp).sum(0), atol=1e-5)


def test_log_prob_matches_tanh_normal_rsample():
    # at the same normal, the sampler's pushed-forward log-prob equals TanhNormal's own (bounds +-3)
    from torchrl.modules import TanhNormal

    from torchrl_atq.loss import reparameterize_at

    loc, scale = torch.randn(6, 2), torch.rand(6, 2) + 0.1
    dist = TanhNormal(loc, scale, low=-3.0, high=3.0)
    noise = torch.randn(4, 2)
    action, logp = reparameterize_at(dist, noise, 1)
    assert torch.allclose(action, dist.transforms[0](loc + scale * noise[:, None]))
    assert torch.allclose(logp, dist.log_prob(action), atol=1e-4)
    # saturated tanh: still finite (pre-image form, never atanh of +-1)
    far = TanhNormal(torch.full((1, 2), 12.0), torch.full((1, 2), 0.5), low=-1.0, high=1.0)
    _, lp = reparameterize_at(far, torch.full((1, 2), 8.2), 1)
    assert torch.isfinite(lp).all()


class FixedPointSampler(SobolNormalSampler):
    """Returns the same points and weights at every draw (to check the loss against a hand computation)."""

    def __init__(self, noise: torch.Tensor, weight: torch.Tensor) -> None:
        super().__init__(dim=noise.shape[-1], max_level=4, base_level=2, estimator="qmc")
        self.fixed_noise, self.fixed_weight = noise, weight

    def sample(self, dim=None, *, batch_shape=(), device=None, dtype=None):
        self.record_draw(None, self.fixed_weight.numel(), self.fixed_weight.numel())
        return self.fixed_noise, self.fixed_weight


def _hand_actor_terms(loss, batch, noise, weight, tanh: bool):
    """``(loss_actor, entropy)`` computed by hand from the loss's own actor and critic parameters."""
    from tensordict import TensorDict
    from torch.distributions import Normal

    obs = batch["observation"]
    n, states = noise.shape[0], obs.shape[0]
    with torch.no_grad(), loss.actor_network_params.to_module(loss.actor_network):
        td = loss.actor_network(TensorDict({"observation": obs}, [states]))
    loc, scale = td["loc"], td["scale"]
    pre = loc + scale * noise[:, None]  # [points, states, act_dim]
    log_prob = Normal(loc, scale).log_prob(pre).sum(-1)
    action = pre
    if tanh:  # change of variables through tanh (bounds -1, 1)
        action = torch.tanh(pre)
        log_prob = log_prob - torch.log1p(-action.pow(2)).sum(-1)
    qs = []
    for k in range(loss.num_qvalue_nets):
        with loss.qvalue_network_params[k].to_module(loss.qvalue_network):
            q_td = TensorDict({"observation": obs.expand(n, states, -1), "action": action}, [n, states])
            qs.append(loss.qvalue_network(q_td)["state_action_value"].squeeze(-1))
    min_q = torch.stack(qs).min(0).values
    alpha = loss.log_alpha.detach().exp()
    return (weight[:, None] * (alpha * log_prob - min_q)).sum(0).mean(), -(weight[:, None] * log_prob).sum(0).mean()


def _fixed_points():
    noise = torch.randn(4, 2, generator=torch.Generator().manual_seed(3))
    weight = torch.tensor([0.5, -0.25, 0.5, 0.25])  # any weights: the loss is linear in them
    return noise, weight


@pytest.mark.parametrize("dist", ["normal", "tanh_normal"])
def test_actor_term_is_the_weighted_sum_over_shared_points(dist):
    """loss_actor = mean_j sum_i w_i (alpha log pi(a_ij|s_j) - min_k Q_k(s_j, a_ij)), a_ij the actor's
    reparameterization at the shared point x_i; entropy = -mean_j sum_i w_i log pi(a_ij|s_j)."""
    torch.manual_seed(0)
    noise, weight = _fixed_points()
    loss = ATQSACLoss(make_actor(dist=dist), make_qvalue(), sampler=FixedPointSampler(noise, weight))
    with torch.no_grad():
        loss.log_alpha.fill_(-0.7)
    batch = make_batch((8,))
    out = loss(batch.clone())
    actor_term, entropy = _hand_actor_terms(loss, batch, noise, weight, tanh=dist == "tanh_normal")
    torch.testing.assert_close(out["loss_actor"].detach(), actor_term, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(out["entropy"], entropy, rtol=1e-4, atol=1e-4)
    assert out["num_points"].item() == 4


def test_non_gaussian_actor_is_rejected():
    net = TensorDictModule(nn.Linear(3, 4), ["observation"], ["params"])
    split = TensorDictModule(lambda p: p.chunk(2, -1), ["params"], ["loc", "scale"])
    from tensordict.nn import TensorDictSequential

    actor = ProbabilisticActor(
        TensorDictSequential(net, split),
        in_keys=["loc", "scale"],
        distribution_class=TruncatedNormal,
        distribution_kwargs={"low": -1.0, "high": 1.0},
    )
    loss = ATQSACLoss(actor, make_qvalue(), max_level=4, base_level=1, target_entropy=-2.0)
    with pytest.raises(TypeError, match="TruncatedNormal"):
        loss(make_batch())


@pytest.mark.parametrize("deactivate_vmap", [False, True])
def test_ensembles_and_lists(deactivate_vmap):
    torch.manual_seed(0)
    actor = make_actor()
    loss = ATQSACLoss(
        actor, make_qvalue(), num_qvalue_nets=5, max_level=4, base_level=1, deactivate_vmap=deactivate_vmap
    )
    out = loss(make_batch())
    out["loss_actor"].backward()
    # the min runs over all critics of the ensemble, and a list of critics keeps their own parameters
    noise, weight = _fixed_points()
    batch = make_batch((8,))
    for loss in (
        ATQSACLoss(
            actor,
            make_qvalue(),
            num_qvalue_nets=5,
            deactivate_vmap=deactivate_vmap,
            sampler=FixedPointSampler(noise, weight),
        ),
        ATQSACLoss(
            actor,
            [make_qvalue() for _ in range(3)],
            num_qvalue_nets=3,
            deactivate_vmap=deactivate_vmap,
            sampler=FixedPointSampler(noise, weight),
        ),
    ):
        actor_term, _ = _hand_actor_terms(loss, batch, noise, weight, tanh=True)
        torch.testing.assert_close(loss(batch.clone())["loss_actor"].detach(), actor_term, rtol=1e-4, atol=1e-4)
    listed_critics = [make_qvalue() for _ in range(3)]
    listed = ATQSACLoss(actor, listed_critics, num_qvalue_nets=3)
    for k, critic in enumerate(listed_critics):
        for name, p in critic.named_parameters():
            assert torch.equal(listed.qvalue_network_params[k].get(tuple(name.split("."))), p.detach()), name


@pytest.mark.parametrize("kwargs", [{"deactivate_vmap": True}, {"actor_critic_call": "loop"}])
def test_vmap_and_loop_give_the_same_actor_loss(actor, qvalue, batch, kwargs):
    def sampler():
        return SobolNormalSampler(max_level=5, base_level=2, generator=torch.Generator().manual_seed(1))

    a = ATQSACLoss(actor, qvalue, sampler=sampler(), actor_critic_call="vmap")
    b = ATQSACLoss(actor, qvalue, sampler=sampler(), **kwargs)
    assert (a.actor_critic_call, b.actor_critic_call) == ("vmap", "loop")
    b.load_state_dict(a.state_dict())
    b.sampler.generator.manual_seed(1)
    la, _ = a.actor_loss(batch)
    lb, _ = b.actor_loss(batch)
    assert torch.allclose(la, lb, atol=1e-5)
    ga = torch.autograd.grad(la, list(a.actor_network_params.values(True, True)))
    gb = torch.autograd.grad(lb, list(b.actor_network_params.values(True, True)))
    assert all(torch.allclose(x, y, atol=1e-5) for x, y in zip(ga, gb, strict=True))


def test_auto_critic_call():
    torch.manual_seed(0)
    small = ATQSACLoss(make_actor(), make_qvalue(), num_qvalue_nets=2)
    large = ATQSACLoss(make_actor(), make_qvalue(), num_qvalue_nets=10)
    # the loop measured faster on the CPU for 2 and 10 critics (benchmarks/update_cost.py)
    assert (small.actor_critic_call, large.actor_critic_call) == ("loop", "loop")
    assert (
        ATQSACLoss(make_actor(), make_qvalue(), num_qvalue_nets=10, actor_critic_call="vmap").actor_critic_call
        == "vmap"
    )
    with pytest.raises(ValueError, match="actor_critic_call"):
        ATQSACLoss(make_actor(), make_qvalue(), actor_critic_call="fast")


def _hand_next_value(loss, td, seed):
    """SAC v2's next-state value min_k (Q'_k(s', a') - alpha log pi(a'|s')), a' drawn with the actor's
    parameters from the global RNG seeded as the loss is, the target critics' parameters."""
    from tensordict import TensorDict

    next_obs = td["next", "observation"]
    torch.manual_seed(seed)
    with torch.no_grad(), loss.actor_network_params.to_module(loss.actor_network):
        dist = loss.actor_network.get_dist(TensorDict({"observation": next_obs}, td.batch_size))
        next_action = dist.rsample()
        log_prob = dist.log_prob(next_action)
        values = []
        for k in range(loss.num_qvalue_nets):
            with loss.target_qvalue_network_params[k].to_module(loss.qvalue_network):
                q_td = TensorDict({"observation": next_obs, "action": next_action}, td.batch_size)
                values.append(loss.qvalue_network(q_td)["state_action_value"].squeeze(-1))
    alpha = loss.log_alpha.detach().exp()
    return torch.stack([v - alpha * log_prob for v in values]).min(0).values


def _hand_targets(reward, done, terminated, next_value, gamma, lmbda):
    """Targets over the last (time) dim, by the backward recursion: lmbda=0 is TD(0), lmbda=1 is TD(1).

    G_t = r_t + gamma (1 - terminated_t) [(1 - lmbda) V(s'_t) + lmbda G_{t+1}], where the recursion stops
    (G_{t+1} replaced by V(s'_t)) at a done step and at the last step of the batch.
    """
    steps = reward.shape[-1]
    targets = torch.empty_like(reward)
    following = None
    for t in reversed(range(steps)):
        bootstrap = next_value[..., t]
        if following is not None:
            mixed = (1 - lmbda) * next_value[..., t] + lmbda * following
            bootstrap = torch.where(done[..., t], next_value[..., t], mixed)
        targets[..., t] = reward[..., t] + gamma * (~terminated[..., t]).to(reward.dtype) * bootstrap
        following = targets[..., t]
    return targets


@pytest.mark.parametrize("value_type", [ValueEstimators.TD0, ValueEstimators.TD1, ValueEstimators.TDLambda])
def test_value_estimators_and_time_batches(value_type):
    """The critic targets of a [envs, time] batch are those of the value estimator configured through
    make_value_estimator, recomputed by hand: TD(0), TD(1) and TD(lambda) over the time dim, with a
    truncation (done, not terminated) that cuts the recursion and a termination that drops the bootstrap."""
    torch.manual_seed(0)
    loss = ATQSACLoss(make_actor(), make_qvalue(), max_level=4, base_level=1, loss_function="l2")
    with torch.no_grad():
        loss.log_alpha.fill_(-0.5)
        for p in loss.target_qvalue_network_params.values(True, True):  # targets differ from the critics
            p.add_(0.3 * torch.randn_like(p))
    gamma, lmbda = 0.9, {ValueEstimators.TD0: 0.0, ValueEstimators.TD1: 1.0, ValueEstimators.TDLambda: 0.7}[value_type]
    kwargs = {"gamma": gamma, **({"lmbda": lmbda} if value_type is ValueEstimators.TDLambda else {})}
    loss.make_value_estimator(value_type, **kwargs)
    td = make_batch((2, 8))  # [envs, time]
    td["next", "done"][0, 3] = True  # truncated: the recursion restarts, the bootstrap stays
    td["next", "done"][1, 5] = td["next", "terminated"][1, 5] = True  # terminated: no bootstrap
    torch.manual_seed(11)  # the critic loss runs first and draws the next actions from the global RNG
    out = loss(td)
    next_value = _hand_next_value(loss, td, seed=11)
    flags = [td["next", key].squeeze(-1) for key in ("done", "terminated")]
    target = _hand_targets(td["next", "reward"].squeeze(-1), *flags, next_value, gamma, lmbda)
    from tensordict import TensorDict

    preds = []
    for k in range(loss.num_qvalue_nets):
        with torch.no_grad(), loss.qvalue_network_params[k].to_module(loss.qvalue_network):
            q_td = TensorDict({"observation": td["observation"], "action": td["action"]}, td.batch_size)
            preds.append(loss.qvalue_network(q_td)["state_action_value"].squeeze(-1))
    preds = torch.stack(preds)
    # td_error (written to the batch as its priority) is max_k |Q_k(s, a) - target|, loss_qvalue the
    # l2 distance summed over the critics and averaged over the batch
    torch.testing.assert_close(td["td_error"], (preds - target).abs().max(0).values, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out["loss_qvalue"].detach(), (preds - target).pow(2).sum(0).mean(), rtol=1e-5, atol=1e-5)
    (out["loss_actor"] + out["loss_qvalue"]).backward()


def test_set_keys_and_value_network_version():
    torch.manual_seed(0)
    actor = make_actor(obs_key="obs", action_key="act")
    qvalue = make_qvalue(obs_key="obs", action_key="act", out_key="q")
    loss = ATQSACLoss(actor, qvalue, max_level=4, base_level=1)
    loss.set_keys(action="act", state_action_value="q")
    out = loss(make_batch(obs_key="obs", action_key="act"))
    assert torch.isfinite(out["loss_actor"])
    # SAC v1 (with a state-value network) keeps working and reports loss_value
    from torchrl.modules import MLP, ValueOperator

    value = ValueOperator(MLP(in_features=3, out_features=1, num_cells=[8]), in_keys=["observation"])
    v1 = ATQSACLoss(make_actor(), make_qvalue(), value, max_level=4, base_level=1)
    out1 = v1(make_batch())
    assert "loss_value" in out1.keys() and "num_points" in out1.keys()


def test_reductions_and_priority_weights(actor, qvalue, batch):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        none = ATQSACLoss(actor, qvalue, max_level=4, base_level=1, reduction="none", scalar_output_mode="non_tensor")
    out = none(batch.clone())
    assert out["loss_actor"].shape == (16,) and out.get_non_tensor("num_points") >= 1
    summed = ATQSACLoss(
        actor,
        qvalue,
        max_level=4,
        base_level=1,
        reduction="sum",
        sampler=SobolNormalSampler(max_level=4, base_level=1, generator=torch.Generator().manual_seed(0)),
    )
    mean = ATQSACLoss(
        actor,
        qvalue,
        max_level=4,
        base_level=1,
        sampler=SobolNormalSampler(max_level=4, base_level=1, generator=torch.Generator().manual_seed(0)),
    )
    mean.load_state_dict(summed.state_dict())
    mean.sampler.generator.manual_seed(0)
    assert torch.allclose(summed.actor_loss(batch)[0], 16 * mean.actor_loss(batch)[0], atol=1e-4)
    # priority weights enter the actor term the way they enter SACLoss's
    weighted = batch.clone()
    weighted["priority_weight"] = torch.linspace(0.0, 2.0, 16)
    mean.sampler.generator.manual_seed(5)
    none.load_state_dict(mean.state_dict(), strict=False)  # none has built its value estimator
    none.sampler.generator = torch.Generator().manual_seed(5)
    unweighted_states = none.actor_loss(batch)[0]
    w_loss = mean.actor_loss(weighted)[0]
    expected = mean._reduce_loss(unweighted_states, weights=weighted["priority_weight"])
    assert torch.allclose(w_loss, expected, atol=1e-5)


def test_soft_update_and_checkpoint(actor, qvalue, batch):
    """The optimizer moves the loss's parameters by Adam's step and leaves the target critics alone; SoftUpdate
    then moves each target to eps * target + (1 - eps) * critic. Both checked by hand over three updates."""
    loss = ATQSACLoss(actor, qvalue, max_level=6, base_level=5)
    eps, lr, adam_eps = 0.9, 1e-2, 1e-8
    updater = SoftUpdate(loss, eps=eps)
    opt = torch.optim.Adam(loss.parameters(), lr=lr, eps=adam_eps)

    def flat(params):
        return torch.cat([v.reshape(-1) for v in params.values(True, True)])

    initial_target = flat(loss.target_qvalue_network_params).clone()
    assert torch.equal(initial_target, flat(loss.qvalue_network_params).detach())
    for step in range(3):
        out = loss(batch)
        opt.zero_grad()
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        before = {
            name: (p.detach().clone(), None if p.grad is None else p.grad.clone())
            for name, p in loss.named_parameters()
        }
        target_before = flat(loss.target_qvalue_network_params).clone()
        opt.step()
        assert torch.equal(flat(loss.target_qvalue_network_params), target_before)  # not an optimized parameter
        if step == 0:
            # Adam's first step: the bias corrections cancel, so each element moves by -lr * g / (|g| + eps)
            assert any(g is not None for _, g in before.values())
            for name, p in loss.named_parameters():
                value, grad = before[name]
                expected = value if grad is None else value - lr * grad / (grad.abs() + adam_eps)
                torch.testing.assert_close(p.detach(), expected, msg=name)
        updater.step()
        expected_target = eps * target_before + (1 - eps) * flat(loss.qvalue_network_params).detach()
        torch.testing.assert_close(flat(loss.target_qvalue_network_params), expected_target)
    assert not torch.equal(initial_target, flat(loss.target_qvalue_network_params))
    loss.sampler.base_level = 2
    fresh = ATQSACLoss(make_actor(), make_qvalue(), max_level=6, base_level=5)
    fresh.make_value_estimator()  # as with SACLoss: the estimator's gamma is in the state dict
    fresh.load_state_dict(loss.state_dict())
    assert fresh.sampler.base_level == 2 and fresh.sampler.total_evaluated == loss.sampler.total_evaluated


@pytest.mark.slow
def test_compile_smoke(actor, qvalue, batch):
    # dynamo capture of the whole forward (the sampler runs outside the graph: torch.compiler.disable).
    # The "eager" backend keeps this test at ~30-50 s on 2 CPU cores: what breaks under compile is the
    # capture, not the code generation. The compiled loss must equal the eager one at the same draw.
    gen = torch.Generator()
    loss = ATQSACLoss(
        actor, qvalue, sampler=SobolNormalSampler(estimator="qmc", max_level=4, base_level=2, generator=gen)
    )
    compiled = torch.compile(loss, backend="eager")
    for seed in range(2):
        gen.manual_seed(seed)
        torch.manual_seed(seed)
        out = compiled(batch)
        gen.manual_seed(seed)
        torch.manual_seed(seed)
        ref = loss(batch)
        for key in ("loss_actor", "loss_qvalue", "loss_alpha", "num_points"):
            assert torch.allclose(out[key], ref[key], atol=1e-6), key
        (out["loss_actor"] + out["loss_qvalue"]).backward()


def test_bad_arguments(actor, qvalue):
    with pytest.raises(ValueError, match="accepted"):
        ATQSACLoss(actor, qvalue, estimator="quasi")
    with pytest.raises(ValueError, match="0 <= b < max_level"):
        ATQSACLoss(actor, qvalue, max_level=4, base_level=4)
    with pytest.raises(ValueError, match="0 <= b <= max_level"):
        ATQSACLoss(actor, qvalue, estimator="qmc", max_level=4, base_level=5)
    with pytest.raises(ValueError, match="max_level"):
        ATQSACLoss(actor, qvalue, max_level=0)
    with pytest.raises(ValueError, match="conflicts"):
        ATQSACLoss(actor, qvalue, estimator="qmc", sampler=SobolNormalSampler(estimator="atq"))
    with pytest.raises(TypeError, match="SobolNormalSampler"):
        ATQSACLoss(actor, qvalue, sampler=object())
    loss = ATQSACLoss(actor, qvalue, sampler=SobolNormalSampler(dim=5, max_level=4))
    with pytest.raises(ValueError, match="built for dim=5"):
        loss(make_batch())


def _composite_dist(batch=5, leaf_classes=None):
    from tensordict import TensorDict
    from tensordict.nn import CompositeDistribution
    from torchrl.modules import IndependentNormal, TanhNormal

    g = torch.Generator().manual_seed(0)
    params = TensorDict(
        {
            "steer": {"loc": torch.randn(batch, 1, generator=g), "scale": torch.rand(batch, 1, generator=g) + 0.2},
            ("gas", "pedal"): {
                "loc": torch.randn(batch, 2, generator=g),
                "scale": torch.rand(batch, 2, generator=g) + 0.2,
            },
            "brake": {"loc": torch.randn(batch, 3, generator=g), "scale": torch.rand(batch, 3, generator=g) + 0.2},
        },
        [batch],
    )
    classes = {"steer": TanhNormal, ("gas", "pedal"): IndependentNormal, "brake": torch.distributions.Normal}
    classes.update(leaf_classes or {})
    return CompositeDistribution(params, classes)


def test_composite_points_split_in_sorted_leaf_order():
    from tensordict.nn import set_composite_lp_aggregate

    from torchrl_atq.loss import action_leaves, action_numel, reparameterize_at, reparameterize_leaves_at

    dist = _composite_dist()
    assert [key for key, _ in action_leaves(dist)] == [("brake",), ("gas", "pedal"), ("steer",)]
    assert action_numel(dist, 1) == 6
    noise = torch.randn(4, 6)
    actions, log_prob = reparameterize_leaves_at(dist, noise, 1)
    columns = {("brake",): slice(0, 3), ("gas", "pedal"): slice(3, 5), ("steer",): slice(5, 6)}
    expected_lp = 0.0
    for key, leaf in action_leaves(dist):
        alone, lp = reparameterize_at(leaf, noise[:, columns[key]], 1)
        assert torch.equal(actions[key], alone), key
        expected_lp = expected_lp + lp
    assert torch.equal(log_prob, expected_lp) and log_prob.shape == (4, 5)
    # and that sum is the composite log-prob the way SACLoss aggregates it (leaves and elements summed)
    td, lp2 = reparameterize_at(dist, noise, 1)
    assert td.batch_size == (4, 5) and torch.equal(td["gas", "pedal"], actions[("gas", "pedal")])
    with set_composite_lp_aggregate(True):
        reference = dist.log_prob(td)
    assert torch.allclose(lp2, reference, atol=1e-4)
    with pytest.raises(ValueError, match="6 elements"):
        reparameterize_leaves_at(dist, torch.randn(4, 5), 1)


def test_composite_non_gaussian_leaf_is_named():
    from torchrl_atq.loss import action_leaves

    dist = _composite_dist(leaf_classes={("gas", "pedal"): torch.distributions.Laplace})
    with pytest.raises(TypeError, match=r"leaf \('gas', 'pedal'\) of the actor's CompositeDistribution, Laplace"):
        action_leaves(dist)


def test_plain_qmc_with_two_to_the_m_points(actor, qvalue, batch):
    # estimator="qmc" at b = M: the 2^M-point estimate I_{2^M} that ATQ is unbiased for
    loss = ATQSACLoss(actor, qvalue, estimator="qmc", max_level=4, base_level=4)
    out = loss(batch)
    assert out["num_points"].item() == 16 and out["xi"].item() == 0
    assert loss.sampler.last_num_evaluated == 16
