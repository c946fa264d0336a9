"""Drop-in conformance with TorchRL's SACLoss, one case per supported configuration.

Every case builds a ``SACLoss`` and an ``ATQSACLoss`` over the same modules, with the same
parameters (constructed under the same seed: ``num_qvalue_nets > 1`` re-initialises the copies
from the global generator, so the state dicts are compared too), and checks

* ``estimator="sac"``: the TensorDict output, the ``td_error`` written to the input, every
  gradient and the tensordict-free call's tuple are *identical* to SACLoss's;
* the default estimator (ATQ) and every other shared-point estimator: the same out keys, the same
  keys and shapes in the output (plus the diagnostics), finite gradients reaching the actor, and
  the same tuple layout from the tensordict-free call.

Cases vary one setting of a small baseline at a time (plus a few combinations), so the file stays
fast: a few seconds on a loaded 2-core machine.
"""

from __future__ import annotations

import contextlib
import functools
import math
import warnings

import pytest
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import (
    CompositeDistribution,
    NormalParamExtractor,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    TensorDictSequential,
    set_composite_lp_aggregate,
)
from torch import nn
from torchrl.data import Bounded, Composite
from torchrl.modules import IndependentNormal, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, ValueEstimators

from torchrl_atq import ATQSACLoss

OBS = 3
#: composite leaves, declared out of sorted order on purpose: "z" (2 elements), "a" (1 element)
LEAVES = {"z": 2, "a": 1}
ACT = sum(LEAVES.values())


# ----------------------------------------------------------------------------- models and data
class _Keys:
    def __init__(self, custom: bool):
        self.obs = "obs" if custom else "observation"
        self.action = "act" if custom else "action"
        self.q = "q" if custom else "state_action_value"
        self.value = "v" if custom else "state_value"
        self.reward = "rew" if custom else "reward"
        self.done = "stop" if custom else "done"
        self.terminated = "term" if custom else "terminated"


class _QNet(nn.Module):
    def __init__(self, in_features: int, composite: bool):
        super().__init__()
        self.composite = composite
        self.linear = nn.Sequential(nn.Linear(in_features + ACT, 8), nn.Tanh(), nn.Linear(8, 1))

    def forward(self, obs, act):
        if isinstance(act, TensorDictBase):
            act = torch.cat([act.get(key) for key in sorted(LEAVES)], -1)
        return self.linear(torch.cat([obs, act], -1))


def _models(case: dict):
    keys = _Keys(case.get("custom_keys", False))
    composite = case.get("composite", False)
    trunk = case.get("shared_trunk", False)
    feature_key, features = keys.obs, OBS
    common = None
    if trunk:  # an encoder shared by actor and critics (what separate_losses is about)
        common = TensorDictModule(nn.Sequential(nn.Linear(OBS, 4), nn.Tanh()), [keys.obs], ["hidden"])
        feature_key, features = "hidden", 4
    head = nn.Sequential(nn.Linear(features, 2 * ACT), NormalParamExtractor())
    if composite:

        def split(loc, scale):
            return loc[..., :2], scale[..., :2], loc[..., 2:], scale[..., 2:]

        params = TensorDictSequential(
            TensorDictModule(head, [feature_key], ["loc", "scale"]),
            TensorDictModule(
                split,
                ["loc", "scale"],
                [("params", "z", "loc"), ("params", "z", "scale"), ("params", "a", "loc"), ("params", "a", "scale")],
            ),
        )
        spec = Composite({keys.action: Composite({"z": Bounded(-1.0, 1.0, (2,)), "a": Bounded(-1.0, 1.0, (1,))})})
        dist_kwargs = {
            "distribution_class": functools.partial(
                CompositeDistribution, distribution_map={"z": TanhNormal, "a": IndependentNormal}
            ),
            "in_keys": ["params"],
        }
    else:
        params = TensorDictModule(head, [feature_key], ["loc", "scale"])
        spec = Bounded(-torch.ones(ACT), torch.ones(ACT), (ACT,))
        dist_kwargs = {"distribution_class": TanhNormal, "in_keys": ["loc", "scale"]}
    if trunk:
        params = TensorDictSequential(common, params)
    actor = ProbabilisticActor(params, out_keys=[keys.action], spec=spec, **dist_kwargs)
    assert isinstance(actor, ProbabilisticTensorDictSequential)

    def qvalue():
        q = ValueOperator(_QNet(features, composite), in_keys=[feature_key, keys.action], out_keys=[keys.q])
        return TensorDictSequential(common, q) if trunk else q

    num_q = case.get("num_qvalue_nets", 2)
    critics = [qvalue() for _ in range(num_q)] if case.get("qvalue_list") else qvalue()
    value = None
    if case.get("version", 2) == 1:
        value = ValueOperator(nn.Linear(OBS, 1), in_keys=[keys.obs], out_keys=[keys.value])
    return keys, actor, critics, value, spec


def _batch(case: dict, keys: _Keys) -> TensorDict:
    shape = tuple(case.get("batch", (6,)))
    g = torch.Generator().manual_seed(7)

    def action():
        if case.get("composite"):
            return TensorDict({k: torch.rand(*shape, d, generator=g) * 2 - 1 for k, d in LEAVES.items()}, shape)
        return torch.rand(*shape, ACT, generator=g) * 2 - 1

    done = torch.zeros(*shape, 1, dtype=torch.bool)
    if case.get("some_done"):
        done.view(-1)[::3] = True
    td = TensorDict(
        {
            keys.obs: torch.randn(*shape, OBS, generator=g),
            keys.action: action(),
            "next": {
                keys.obs: torch.randn(*shape, OBS, generator=g),
                keys.reward: torch.randn(*shape, 1, generator=g),
                keys.done: done.clone(),
                keys.terminated: done.clone(),
            },
        },
        shape,
    )
    if case.get("priority_weight"):
        td["priority_weight"] = torch.rand(shape, generator=g) + 0.5
    return td


_LOSS_KWARGS = (
    "num_qvalue_nets",
    "reduction",
    "separate_losses",
    "deactivate_vmap",
    "scalar_output_mode",
    "skip_done_states",
    "fixed_alpha",
    "min_alpha",
    "max_alpha",
    "delay_actor",
    "loss_function",
    "alpha_init",
    "target_entropy",
)


def _build(case: dict, cls, seed: int = 0, **extra):
    """``(loss, batch)``: the models and the loss built under one seed (same init for both classes)."""
    torch.manual_seed(seed)
    keys, actor, critics, value, spec = _models(case)
    kwargs = {k: case[k] for k in _LOSS_KWARGS if k in case}
    if case.get("composite"):
        kwargs["action_spec"] = spec
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # reduction="none" without scalar_output_mode warns (in both)
        loss = cls(actor, critics, value, **kwargs, **extra)
    if case.get("custom_keys"):
        loss.set_keys(
            state_action_value=keys.q, reward=keys.reward, done=keys.done, terminated=keys.terminated, value=keys.value
        )
    if "value_estimator" in case:
        hp = {"gamma": 0.9, **({"lmbda": 0.8} if case["value_estimator"] is ValueEstimators.TDLambda else {})}
        loss.make_value_estimator(case["value_estimator"], **hp)
    return loss, _batch(case, keys)


# every SACLoss configuration, one setting off the baseline (v2, 2 critics, TD0, mean) at a time
CASES = {
    "v2": {},
    "v1": {"version": 1},
    "one_critic": {"num_qvalue_nets": 1},
    "ensemble3": {"num_qvalue_nets": 3},
    "ensemble3_v1": {"num_qvalue_nets": 3, "version": 1},
    "critic_list": {"num_qvalue_nets": 2, "qvalue_list": True},
    "td1_time": {"value_estimator": ValueEstimators.TD1, "batch": (2, 4)},
    "tdlambda_time_v1": {"value_estimator": ValueEstimators.TDLambda, "batch": (2, 4), "version": 1},
    "sum": {"reduction": "sum"},
    "none_exclude": {"reduction": "none"},
    "none_non_tensor_v1": {"reduction": "none", "scalar_output_mode": "non_tensor", "version": 1},
    "separate_losses_trunk": {"separate_losses": True, "shared_trunk": True},
    "separate_losses_trunk_v1": {"separate_losses": True, "shared_trunk": True, "version": 1},
    "priority_weights": {"priority_weight": True},
    "priority_weights_none": {"priority_weight": True, "reduction": "none", "scalar_output_mode": "non_tensor"},
    "composite": {"composite": True},
    "composite_v1_ensemble3": {"composite": True, "version": 1, "num_qvalue_nets": 3},
    # TorchRL's composite log-prob setting: SACLoss aggregates (sums) the leaves either way
    "composite_lp_aggregate": {"composite": True, "lp_aggregate": True},
    "set_keys": {"custom_keys": True},
    "set_keys_v1_composite": {"custom_keys": True, "version": 1, "composite": True},
    "no_vmap": {"deactivate_vmap": True},
    "no_vmap_v1_ensemble3": {"deactivate_vmap": True, "version": 1, "num_qvalue_nets": 3},
    "skip_done_states": {"skip_done_states": True, "some_done": True},
    "alpha_options": {
        "fixed_alpha": True,
        "alpha_init": 0.3,
        "target_entropy": -1.5,
        "loss_function": "l2",
        "delay_actor": True,
    },
    "alpha_bounds": {"min_alpha": 0.1, "max_alpha": 2.0, "alpha_init": 3.0},
}


def _in_lp_mode(test):
    """Run ``test(name, ...)`` under the case's ``set_composite_lp_aggregate`` mode, if it has one."""

    @functools.wraps(test)
    def wrapper(name, *args, **kwargs):
        mode = CASES[name].get("lp_aggregate")
        with set_composite_lp_aggregate(mode) if mode is not None else contextlib.nullcontext():
            return test(name, *args, **kwargs)

    return wrapper


def _all_grads(loss) -> dict:
    return {name: p.grad for name, p in loss.named_parameters() if p.grad is not None}


def _total(out: TensorDictBase) -> torch.Tensor:
    return sum(out[k].sum() for k in out.keys() if isinstance(k, str) and k.startswith("loss_"))


def _kwargs_call(loss, td: TensorDictBase) -> dict:
    """The tensordict-free call's keyword arguments: one per in key, nested keys joined by ``_``."""
    return {"_".join((key,) if isinstance(key, str) else key): td.get(key) for key in loss.in_keys}


def _scalars_in_output(case: dict) -> bool:
    return case.get("reduction", "mean") != "none" or case.get("scalar_output_mode") == "non_tensor"


def _tuple_call_works(case: dict) -> bool:
    """Where SACLoss's own tensordict-free call works (checked here: it is compared, not assumed).

    Not with ``reduction="none"`` and excluded scalars (its out keys name ``alpha``, absent from
    the output), nor with a composite actor (its ``in_keys`` list the intermediate ``"params"``).
    """
    return _scalars_in_output(case) and not case.get("composite")


#: why SACLoss's own tensordict-free call fails in the cases the tuple checks skip (see _tuple_call_works)
TUPLE_CALL_REFUSALS = {
    # its out keys name alpha, which reduction="none" with excluded scalars leaves out of the output
    "none_exclude": r'key "alpha" not found in TensorDict with keys \[\W*loss_actor\W+loss_alpha\W+loss_qvalue\W*\]',
    # its in keys list the intermediate "params", passed in as given and then missing the leaves' entries
    "composite": r"no param z found in params",
}


@pytest.mark.parametrize("estimator", [None, "sac", "atq"])
@pytest.mark.parametrize("name", list(TUPLE_CALL_REFUSALS))
def test_sacloss_tuple_call_limits_are_sacloss_own(name, estimator):
    # the cases the tuple checks skip fail in SACLoss itself, and ATQSACLoss fails there the same way
    case = CASES[name]
    assert not _tuple_call_works(case)
    loss, td = _build(case, SACLoss) if estimator is None else _build(case, ATQSACLoss, estimator=estimator)
    with pytest.raises(KeyError, match=TUPLE_CALL_REFUSALS[name]):
        loss(**_kwargs_call(loss, td))


def _assert_sacloss_keys_plus_diagnostics(case, out_sac, out_atq):
    """ATQSACLoss's output holds SACLoss's keys, plus the diagnostics where scalars are written."""
    expected_keys = set(out_sac.keys())
    if _scalars_in_output(case):
        expected_keys |= set(ATQSACLoss.DIAGNOSTIC_KEYS)
    assert set(out_atq.keys()) == expected_keys


@pytest.mark.parametrize("name", list(CASES))
@_in_lp_mode
def test_sac_estimator_is_identical_to_sacloss(name):
    case = CASES[name]
    sac, td = _build(case, SACLoss)
    atq, _ = _build(case, ATQSACLoss, estimator="sac")
    sac_state = sac.state_dict()
    atq_state = {k: v for k, v in atq.state_dict().items() if not k.startswith("sampler.")}
    assert sac_state.keys() == atq_state.keys()
    assert all(torch.equal(sac_state[k], atq_state[k]) for k in sac_state), "same seed, same parameters"
    assert atq.out_keys == sac.out_keys
    td_sac, td_atq = td.clone(), td.clone()
    torch.manual_seed(1)
    out_sac = sac(td_sac)
    torch.manual_seed(1)
    out_atq = atq(td_atq)
    _assert_sacloss_keys_plus_diagnostics(case, out_sac, out_atq)
    for key in out_sac.keys():
        a, b = out_sac.get(key), out_atq.get(key)
        assert torch.equal(a, b) if isinstance(a, torch.Tensor) else a == b, key
    assert torch.equal(td_sac["td_error"], td_atq["td_error"])
    _total(out_sac).backward()
    _total(out_atq).backward()
    g_sac, g_atq = _all_grads(sac), _all_grads(atq)
    assert g_sac.keys() == g_atq.keys() and g_sac
    assert all(torch.equal(g_sac[k], g_atq[k]) for k in g_sac), "identical gradients"
    if _tuple_call_works(case):
        # the tensordict-free call: SACLoss's tuple, value for value
        torch.manual_seed(2)
        tuple_sac = sac(**_kwargs_call(sac, td))
        torch.manual_seed(2)
        tuple_atq = atq(**_kwargs_call(atq, td))
        assert isinstance(tuple_atq, tuple) and len(tuple_atq) == len(tuple_sac) == len(sac.out_keys)
        assert all(
            torch.equal(torch.as_tensor(a), torch.as_tensor(b)) for a, b in zip(tuple_sac, tuple_atq, strict=True)
        )


@pytest.mark.parametrize("name", list(CASES))
@_in_lp_mode
def test_default_estimator_has_sacloss_layout(name):
    case = CASES[name]
    sac, td = _build(case, SACLoss)
    atq, _ = _build(case, ATQSACLoss, max_level=4, base_level=2)
    assert atq.estimator == "atq" and atq.out_keys == sac.out_keys
    out_sac, out_atq = sac(td.clone()), atq(td.clone())
    _assert_sacloss_keys_plus_diagnostics(case, out_sac, out_atq)
    for key in out_sac.keys():
        a, b = out_sac.get(key), out_atq.get(key)
        if isinstance(a, torch.Tensor):
            assert a.shape == b.shape and a.dtype == b.dtype, key
            assert torch.isfinite(b).all(), key
    _total(out_atq).backward()
    grads = _all_grads(atq)
    assert all(torch.isfinite(g).all() for g in grads.values())
    actor_grads = [g for k, g in grads.items() if k.startswith("actor_network_params")]
    assert actor_grads and any(float(g.abs().sum()) > 0 for g in actor_grads)
    if _tuple_call_works(case):
        got = atq(**_kwargs_call(atq, td))
        ref = sac(**_kwargs_call(sac, td))
        assert len(got) == len(ref) == len(sac.out_keys)
        assert [torch.as_tensor(x).shape for x in got] == [torch.as_tensor(x).shape for x in ref]


@pytest.mark.parametrize("estimator", ["qmc", "mc", "atq_mc", "stochastic_qmc"])
@pytest.mark.parametrize("name", ["composite_v1_ensemble3", "tdlambda_time_v1"])
def test_every_shared_point_estimator(name, estimator):
    case = CASES[name]
    atq, td = _build(case, ATQSACLoss, estimator=estimator, max_level=4, base_level=1)
    out = atq(td)
    _total(out).backward()
    assert all(torch.isfinite(g).all() for g in _all_grads(atq).values())
    assert int(out["base_level"]) == (0 if estimator == "stochastic_qmc" else 1)
    assert int(out["num_points"]) == atq.sampler.last_num_evaluated


@pytest.mark.parametrize("how", ["keyword", "setter"])
def test_diagnostics_opt_in_to_the_tuple(how):
    case = CASES["v1"]
    atq, td = _build(case, ATQSACLoss, max_level=4, base_level=2)
    default = list(atq.out_keys)
    assert len(default) == 6 and not set(ATQSACLoss.DIAGNOSTIC_KEYS) & set(default)
    if how == "keyword":
        atq, td = _build(case, ATQSACLoss, max_level=4, base_level=2, diagnostic_out_keys=True)
    else:
        atq.out_keys = [*atq.out_keys, *ATQSACLoss.DIAGNOSTIC_KEYS]
    assert atq.out_keys == [*default, *ATQSACLoss.DIAGNOSTIC_KEYS]
    values = atq(**_kwargs_call(atq, td))
    assert len(values) == 9
    num_points, base_level, xi = values[-3:]
    assert int(num_points) == atq.sampler.last_num_evaluated and int(base_level) == 2
    assert int(xi) == atq.sampler.last_xi
    with pytest.raises(TypeError, match="diagnostic_out_keys"):
        _build(case, ATQSACLoss, diagnostic_out_keys="yes")


def test_composite_actor_term_in_chunks_matches_one_call():
    # the per-leaf actions go through the chunked critic path too (one point per chunk here)
    from torchrl_atq import SobolNormalSampler

    def build(chunk_rows):
        sampler = SobolNormalSampler(max_level=4, base_level=2, generator=torch.Generator().manual_seed(3))
        return _build(CASES["composite_v1_ensemble3"], ATQSACLoss, sampler=sampler, actor_chunk_rows=chunk_rows)

    (whole, td), (chunked, _) = build(None), build(CASES["composite_v1_ensemble3"].get("batch", (6,))[0])
    a, _ = whole.actor_loss(td)
    b, _ = chunked.actor_loss(td)
    assert whole.sampler.last_num_evaluated > 1 and torch.allclose(a, b, atol=1e-6)
    params = [p for p in whole.actor_network_params.values(True, True) if p.requires_grad]
    params_c = [p for p in chunked.actor_network_params.values(True, True) if p.requires_grad]
    for ga, gb in zip(torch.autograd.grad(a, params), torch.autograd.grad(b, params_c), strict=True):
        assert torch.allclose(ga, gb, atol=1e-5)


# ----------------------------------------------------------------------------- private surface
#: every private TorchRL member the shared actor term (torchrl_atq/actor_term.py, used by every ATQ
#: loss) and torchrl_atq/loss.py still use (none has a public equivalent in torchrl 0.14.1), where it
#: comes from, and the parameters passed to it. A TorchRL upgrade that moves one fails here with its name
#: instead of deep inside a training run. The critics' vmap is read by name (``critics_vmap_attr``,
#: checked below; tests/test_sac_family.py checks it for CrossQ, TQC and CQL).
PRIVATE_TORCHRL_MEMBERS = {
    # SACLoss / LossModule members (looked up on a built SACLoss)
    "_alpha": ("torchrl.objectives.SACLoss", None),  # alpha = exp(log_alpha), clamped, no grad
    "_maybe_get_priority_weight": ("torchrl.objectives.SACLoss", ("tensordict",)),
    "_reduce_loss": ("torchrl.objectives.SACLoss", ("loss", "tensordict", "weights")),
    "_make_vmap": ("torchrl.objectives.SACLoss", ()),  # overridden: builds _loop_qnetworkN0 too
    # module-level helpers
    "_vmap_func": ("torchrl.objectives.utils", ("module", "pseudo_vmap")),
}


def _private_names_used_by_loss_module() -> set[str]:
    """Private names actor_term.py and loss.py read from ``self`` / ``super()`` or import, minus their own."""
    import ast
    import inspect

    import torchrl_atq.actor_term as actor_term_module
    import torchrl_atq.loss as loss_module

    own, used = set(), set()
    for module in (actor_term_module, loss_module):
        tree = ast.parse(inspect.getsource(module))
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and not (node.module or "").startswith("torchrl_atq"):
                used |= {a.name for a in node.names if a.name.startswith("_") and not a.name.startswith("__")}
            elif isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
                base = node.value
                is_self = isinstance(base, ast.Name) and base.id == "self"
                is_super = isinstance(base, ast.Call) and getattr(base.func, "id", None) == "super"
                if is_self or is_super:
                    (own if isinstance(node.ctx, ast.Store) else used).add(node.attr)
            elif isinstance(node, ast.ClassDef) and node.name in ("SharedPointActorTerm", "ATQSACLoss"):
                for item in node.body:
                    if isinstance(item, ast.FunctionDef) and item.name.startswith("_"):
                        if not hasattr(SACLoss, item.name):
                            own.add(item.name)
    return used - own


def test_private_torchrl_members_still_exist():
    import importlib
    import inspect

    used = _private_names_used_by_loss_module()
    assert used == set(PRIVATE_TORCHRL_MEMBERS), (
        "torchrl_atq/actor_term.py and loss.py use private members not listed in PRIVATE_TORCHRL_MEMBERS (or "
        f"no longer use listed ones): unlisted {sorted(used - set(PRIVATE_TORCHRL_MEMBERS))}, "
        f"unused {sorted(set(PRIVATE_TORCHRL_MEMBERS) - used)}"
    )
    sac, _ = _build(CASES["v2"], SACLoss)
    moved = []
    if not callable(getattr(sac, ATQSACLoss.critics_vmap_attr, None)):
        moved.append(f"SACLoss has no {ATQSACLoss.critics_vmap_attr} (its vmap over the critics)")
    for name, (where, params) in PRIVATE_TORCHRL_MEMBERS.items():
        owner = sac if where == "torchrl.objectives.SACLoss" else importlib.import_module(where)
        try:
            member = getattr(owner, name)
        except AttributeError:
            moved.append(f"{where}.{name} is gone")
            continue
        if params:
            accepted = inspect.signature(member).parameters
            missing = [p for p in params if p not in accepted]
            if missing:
                moved.append(f"{where}.{name} no longer takes {missing} (takes {list(accepted)})")
    assert not moved, "TorchRL moved private members ATQSACLoss relies on: " + "; ".join(moved)


# ----------------------------------------------------------------------------- only the actor term changes
def _hand_weighted_log_prob(loss, td: TensorDictBase, noise: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """``sum_i w_i log pi(a_ij|s_j)`` at the points ``x_i``, by hand: the coordinates of a point are split over the
    actor's leaves in sorted key order; a leaf's log-density at ``a = T(loc + scale x)`` is the normal's at its
    pre-image, ``-x^2/2 - log(scale) - log(2 pi)/2``, minus ``log(1 - tanh(pre)^2)`` for a TanhNormal leaf
    (bounds -1 and 1, where the rescale is the identity), summed over elements and leaves."""
    with torch.no_grad(), loss.actor_network_params.to_module(loss.actor_network):
        dist = loss.actor_network.get_dist(td)
    leaves = [dist.dists[key] for key in sorted(dist.dists)] if isinstance(dist, CompositeDistribution) else [dist]
    n, start, log_prob = noise.shape[0], 0, 0.0
    for leaf in leaves:
        root = leaf
        while not isinstance(root, torch.distributions.Normal):
            root = root.base_dist
        loc, scale = root.loc, root.scale  # [*batch, elements]
        size = loc.shape[-1]
        x = noise[:, start : start + size].to(loc.dtype).reshape(n, *([1] * td.ndim), size)
        pre = loc + scale * x
        lp = -0.5 * x**2 - scale.log() - 0.5 * math.log(2 * math.pi)
        if isinstance(leaf, TanhNormal):
            assert float(leaf.low.min()) == -1 and float(leaf.high.max()) == 1
            lp = lp - 2 * (math.log(2) - pre - torch.nn.functional.softplus(-2 * pre))  # log(1 - tanh(pre)^2)
        log_prob = log_prob + lp.sum(-1)
        start += size
    assert start == noise.shape[1]
    return (weight.to(noise.dtype).reshape(n, *([1] * td.ndim)) * log_prob).sum(0)


def record_draws(sampler) -> list:
    """Keep every ``(noise, weight)`` the sampler returns (in a list, returned)."""
    draws, sample = [], sampler.sample

    def recording(*args, **kwargs):
        out = sample(*args, **kwargs)
        draws.append(out)
        return out

    sampler.sample = recording
    return draws


def assert_only_the_actor_term_changes(ref, atq, td: TensorDictBase, exact_grads=("qvalue_network_params",)):
    """Under a shared-point estimator, ``atq`` (the ATQ loss) and ``ref`` (its TorchRL parent, same modules and
    parameters) differ in their actor term only. ``ref``'s actor term is replaced by ATQ's actor loss and a weighted
    log-prob computed by hand from the sampler's points; then with the same seed every other output (the critic
    terms, their targets' one-sample next actions, ``td_error``) is equal bit for bit, with equal critic gradients,
    and ``loss_alpha`` and ``entropy`` (the parent's own terms of that log-prob, and the log-prob where the parent
    outputs it) agree to rounding."""
    meta_key = next(iter(ref.actor_loss(td.clone())[1]))  # where the parent's alpha term reads its log-prob
    with torch.no_grad():  # alpha = 1 (log alpha = 0) would zero the alpha term whatever its log-prob
        for loss in (ref, atq):
            loss.log_alpha.fill_(-0.4)
    draws = record_draws(atq.sampler)
    td_ref, td_atq = td.clone(), td.clone()
    torch.manual_seed(1)
    out_atq = atq(td_atq)
    assert len(draws) == 1 and draws[0][0].shape[0] == atq.sampler.last_num_evaluated >= 1
    log_prob = _hand_weighted_log_prob(atq, td, *draws[0])
    ref.actor_loss = lambda _: (out_atq.get("loss_actor").detach(), {meta_key: log_prob})
    torch.manual_seed(1)
    out_ref = ref(td_ref)
    assert set(out_ref.keys()) <= set(out_atq.keys())
    for key in out_ref.keys():
        a, b = out_ref.get(key), out_atq.get(key)
        if key in ("loss_alpha", "entropy", meta_key):  # the log-prob itself, where the parent outputs it
            torch.testing.assert_close(b.detach(), a.detach(), rtol=1e-5, atol=1e-6, msg=key)
        elif key != "loss_actor":
            assert torch.equal(a, b) if isinstance(a, torch.Tensor) else a == b, key
    if "td_error" in td_ref.keys():
        assert torch.equal(td_ref["td_error"], td_atq["td_error"])
    critic_terms = [k for k in out_ref.keys() if k.startswith("loss_") and k not in ("loss_actor", "loss_alpha")]
    sum(out_ref.get(k).sum() for k in critic_terms).backward()
    sum(out_atq.get(k).sum() for k in critic_terms).backward()
    g_ref, g_atq = _all_grads(ref), _all_grads(atq)
    shared = [k for k in g_ref if k.startswith(exact_grads)]
    assert shared and g_ref.keys() == g_atq.keys()
    assert all(torch.equal(g_ref[k], g_atq[k]) for k in shared), "the critic terms' gradients"
    return out_ref, out_atq


@pytest.mark.parametrize("name", list(CASES))
@_in_lp_mode
def test_default_estimator_changes_only_the_actor_term(name):
    # the README: a drop-in replacement whose actor term only changes
    case = CASES[name]
    sac, td = _build(case, SACLoss)
    # level_decay != 1: the base level never cancels, so the weights always differ from a plain mean
    atq, _ = _build(case, ATQSACLoss, max_level=4, base_level=2, level_decay=1.5)
    assert_only_the_actor_term_changes(sac, atq, td)
