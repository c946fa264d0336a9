"""EDACLoss and AWACLoss against hand computations that follow CORL's reference code step by step
(algorithms/offline/edac.py, awac.py), on tiny ensembles and batches; ATQ on the EDAC backbone."""

from __future__ import annotations

import itertools

import pytest
import torch
from conftest import make_actor, make_batch, make_qvalue
from tensordict import TensorDict
from torch import nn
from torchrl.modules import ValueOperator
from torchrl.objectives import SACLoss

from torchrl_atq import ATQEDACLoss
from torchrl_atq.objectives import AWACLoss, EDACLoss

OBS, ACT = 3, 2


class LinearQ(nn.Module):
    def __init__(self):
        super().__init__()
        self.linear = nn.Linear(OBS + ACT, 1)

    def forward(self, obs, act):
        return self.linear(torch.cat([obs, act], -1))


def _q(loss, i, obs, act, target=False):
    """Critic ``i`` (or its target) at ``(obs, act)``: its network called with its own parameters."""
    params = (loss.target_qvalue_network_params if target else loss.qvalue_network_params)[i]
    flat = {k.removeprefix("module."): v for k, v in params.flatten_keys(".").items()}
    return torch.func.functional_call(loss.qvalue_network.module, flat, (obs, act))


# ------------------------------------------------------------------------------ EDAC
def test_edac_diversity_of_linear_critics_is_their_weights_cosines():
    """For linear critics dQ_k/da is the action part of critic k's weights, whatever the state: the
    term is ``sum_{i != j} cos(w_i, w_j) / (N - 1)``, computed here from the weights alone."""
    torch.manual_seed(0)
    qvalue = ValueOperator(LinearQ(), in_keys=["observation", "action"])
    loss = EDACLoss(make_actor(), qvalue, num_qvalue_nets=3, eta=1.0)
    weights = loss.qvalue_network_params["module", "linear", "weight"].detach()  # [3, 1, OBS + ACT]
    w = weights[:, 0, OBS:]
    g = w / w.norm(dim=-1, keepdim=True)
    expected = sum(float(g[i] @ g[j]) for i, j in itertools.permutations(range(3), 2)) / 2
    got = loss.ensemble_diversity(make_batch((16,)))
    assert got.item() == pytest.approx(expected, rel=1e-5)
    assert loss.ensemble_diversity(make_batch((16,)), reduce=False).shape == (16,)


def test_edac_diversity_matches_corls_computation_on_an_mlp_ensemble():
    """CORL's _critic_diversity_loss, transcribed with one autograd call per critic and per state."""
    torch.manual_seed(1)
    loss = EDACLoss(make_actor(), make_qvalue(), num_qvalue_nets=4, eta=1.0)
    td = make_batch((5,), seed=3)
    obs, act = td["observation"], td["action"]
    total = 0.0
    for b in range(5):
        grads = []
        for k in range(4):
            a = act[b].clone().requires_grad_(True)
            (g,) = torch.autograd.grad(_q(loss, k, obs[b], a).sum(), a)
            grads.append(g / (g.norm() + 1e-10))
        total += sum(float(grads[i] @ grads[j]) for i in range(4) for j in range(4) if i != j)
    expected = total / 5 / (4 - 1)
    assert loss.ensemble_diversity(td).item() == pytest.approx(expected, rel=1e-5, abs=1e-6)


def test_edac_loss_is_sac_n_plus_eta_times_the_diversity_and_trains_the_critics_by_it():
    torch.manual_seed(2)
    actor, qvalue = make_actor(), make_qvalue()
    edac = EDACLoss(actor, qvalue, num_qvalue_nets=3, eta=2.5, loss_function="l2")
    sac_n = SACLoss(actor, qvalue, num_qvalue_nets=3, loss_function="l2")
    sac_n.load_state_dict(edac.state_dict(), strict=False)
    td = make_batch((8,))
    torch.manual_seed(5)
    out_e = edac(td.clone())
    torch.manual_seed(5)
    out_s = sac_n(td.clone())
    diversity = edac.ensemble_diversity(td)
    assert torch.allclose(out_e["loss_qvalue"], out_s["loss_qvalue"] + 2.5 * diversity, atol=1e-6)
    assert torch.equal(out_e["loss_actor"], out_s["loss_actor"])
    assert out_e["ensemble_diversity"] == pytest.approx(diversity.item(), abs=1e-6)
    # the term's own gradient reaches the critics' parameters (second-order, through dQ/da)
    params = list(edac.qvalue_network_params.values(True, True))
    grads = torch.autograd.grad(edac.ensemble_diversity(td), params, allow_unused=True)
    assert any(g is not None and g.abs().sum() > 0 for g in grads)


def test_edac_refuses_what_it_cannot_be():
    with pytest.raises(ValueError, match="num_qvalue_nets must be >= 2"):
        EDACLoss(make_actor(), make_qvalue(), num_qvalue_nets=1)
    with pytest.raises(ValueError, match="eta must be a number >= 0"):
        EDACLoss(make_actor(), make_qvalue(), num_qvalue_nets=2, eta=-1.0)


def test_atq_on_edac_keeps_edacs_critic_term_and_sac_estimator_is_edac():
    torch.manual_seed(3)
    actor, qvalue = make_actor(), make_qvalue()
    edac = EDACLoss(actor, qvalue, num_qvalue_nets=3, eta=1.0)
    sac_kind = ATQEDACLoss(actor, qvalue, num_qvalue_nets=3, eta=1.0, estimator="sac")
    sac_kind.load_state_dict(edac.state_dict(), strict=False)
    td = make_batch((8,))
    torch.manual_seed(7)
    a = edac(td.clone())
    torch.manual_seed(7)
    b = sac_kind(td.clone())
    for key in ("loss_actor", "loss_qvalue", "loss_alpha", "ensemble_diversity"):
        assert torch.equal(a[key], b[key]), key
    atq = ATQEDACLoss(actor, qvalue, num_qvalue_nets=3, eta=1.0, max_level=4, base_level=2)
    atq.load_state_dict(edac.state_dict(), strict=False)
    out = atq(td.clone())
    assert int(out["num_points"]) >= 4 and torch.isfinite(out["loss_actor"])
    assert out["ensemble_diversity"] == pytest.approx(edac.ensemble_diversity(td).item(), abs=1e-6)


# ------------------------------------------------------------------------------ AWAC
def _awac(num=2, lam=1 / 3, **kw):
    torch.manual_seed(4)
    actor = make_actor(dist="normal")
    return AWACLoss(actor, make_qvalue(), num_qvalue_nets=num, awac_lambda=lam, **kw), actor


def _policy(actor, obs):
    """loc and scale of the actor at ``obs``, called as a plain module."""
    td = actor.module[0](TensorDict({"observation": obs}, obs.shape[:-1]))
    return td["loc"], td["scale"]


def test_awac_weights_and_actor_loss_by_hand():
    loss, actor = _awac()
    td = make_batch((6,), seed=1)
    obs, act = td["observation"], td["action"]
    with loss.actor_network_params.to_module(actor):
        loc, scale = _policy(actor, obs)
    torch.manual_seed(11)
    pi = torch.distributions.Normal(loc, scale).sample().clamp(-1, 1)  # CORL's actor(states), clipped
    with torch.no_grad():
        q_data = torch.min(_q(loss, 0, obs, act), _q(loss, 1, obs, act))
        v = torch.min(_q(loss, 0, obs, pi), _q(loss, 1, obs, pi))
        weights = torch.exp((q_data - v) / (1 / 3)).clamp_max(100.0)
    log_prob = torch.distributions.Normal(loc, scale).log_prob(act).sum(-1, keepdim=True)
    expected = (-log_prob * weights).mean()
    torch.manual_seed(11)
    got, meta = loss.actor_loss(td)
    assert torch.allclose(meta["weight"], weights, rtol=1e-5)
    assert got.item() == pytest.approx(expected.item(), rel=1e-5)
    # the weights carry no gradient: the loss's gradient is the weighted likelihood's
    (g_loc,) = torch.autograd.grad(got, [next(iter(loss.actor_network_params.values(True, True)))])
    assert torch.isfinite(g_loc).all()


def test_awac_weights_are_clipped_at_exp_adv_max():
    loss, _ = _awac(lam=1e-6)  # any positive advantage overflows exp(A / lambda)
    _, meta = loss.actor_loss(make_batch((64,), seed=2))
    w, adv = meta["weight"], meta["advantage"]
    assert (w[adv > 0] == 100.0).all() and (w[adv < -1e-3] < 1e-3).all()
    assert (adv > 0).any()


def test_awac_critic_loss_by_hand():
    loss, actor = _awac(gamma=0.9)
    with torch.no_grad():  # targets apart from the online critics, as after some soft updates
        for t in loss.target_qvalue_network_params.values(True, True):
            t.add_(0.1 * torch.randn_like(t))
    td = make_batch((6,), seed=4)
    td["next", "terminated"][2] = True
    nobs = td["next", "observation"]
    with loss.actor_network_params.to_module(actor):
        loc, scale = _policy(actor, nobs)
    torch.manual_seed(12)
    next_action = torch.distributions.Normal(loc, scale).sample().clamp(-1, 1)
    with torch.no_grad():
        q_next = torch.min(_q(loss, 0, nobs, next_action, True), _q(loss, 1, nobs, next_action, True))
        target = td["next", "reward"] + 0.9 * (~td["next", "terminated"]).float() * q_next
    expected = sum(((_q(loss, k, td["observation"], td["action"]) - target) ** 2).mean() for k in range(2))
    torch.manual_seed(12)
    got, _ = loss.qvalue_loss(td)
    assert got.item() == pytest.approx(expected.item(), rel=1e-5)


def test_awac_trains_through_the_recipes_update_step():
    """Its parameter groups and target critics are what SACUpdate expects: an Adam step moves the
    actor and the critics, and the soft update moves the target critics."""
    from torchrl_atq.recipes.training.update import SACUpdate

    loss, _ = _awac()
    update = SACUpdate(loss, lr=1e-3, target_update_polyak=0.5)
    before = loss.target_qvalue_network_params.clone()
    out = update(make_batch((8,)))
    assert {"loss_actor", "loss_qvalue"} <= set(out.keys())
    assert [g["name"] for g in update.optimizer.param_groups] == ["actor", "critic"]
    assert not torch.equal(
        before["module", "mlp", "0", "weight"], loss.target_qvalue_network_params["module", "mlp", "0", "weight"]
    )


def test_awac_refuses_bad_settings():
    actor = make_actor(dist="normal")
    for kwargs, message in (
        ({"awac_lambda": 0}, "awac_lambda must be a number > 0"),
        ({"exp_adv_max": -1.0}, "exp_adv_max must be a number > 0"),
        ({"gamma": 1.5}, r"gamma must be a number in \[0, 1\]"),
        ({"num_qvalue_nets": 0}, "num_qvalue_nets must be an integer >= 1"),
    ):
        with pytest.raises(ValueError, match=message):
            AWACLoss(actor, make_qvalue(), **kwargs)
