"""benchmarks/estimator_accuracy.py: exactness of its block-sum evaluation, and a tiny run."""

from __future__ import annotations

import csv
import importlib.util
import math
import pathlib
import sys

import pytest
import torch
from conftest import make_actor, make_batch, make_qvalue

from torchrl_atq.analysis import accuracy
from torchrl_atq.estimators import (
    ESTIMATORS,
    draw_level,
    effective_base_level,
    estimator_weights,
    two_level_weights,
)
from torchrl_atq.loss import ATQSACLoss
from torchrl_atq.qmc import scrambled_sobol_normal
from torchrl_atq.sampler import SobolNormalSampler

ROOT = pathlib.Path(__file__).resolve().parents[1]
EPS32 = torch.finfo(torch.float32).eps


def _load():
    spec = importlib.util.spec_from_file_location("estimator_accuracy", ROOT / "benchmarks" / "estimator_accuracy.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


acc = _load()


@pytest.mark.parametrize("estimator", [e for e in ESTIMATORS if e != "sac"])
@pytest.mark.parametrize("decay", [1.0, 1.5])
def test_block_sums_reproduce_every_library_weight_vector(estimator, decay):
    """sum_i w_i h_i == c . B for every weight vector the library makes (float64, exact up to rounding)."""
    M = 6
    g = torch.Generator().manual_seed(0)
    h = torch.randn(2**M, 5, generator=g, dtype=torch.float64)
    blocks = torch.stack([h[sl].sum(0) for sl in accuracy.block_slices(M)])
    for b in range(M):
        be = effective_base_level(estimator, b)
        xis = range(1, M - be + 1) if estimator in ("atq", "atq_mc", "stochastic_qmc") else [None]
        for xi in xis:
            w = estimator_weights(estimator, M, b, xi=xi, level_decay=decay)
            direct = w @ h[: w.numel()]
            scale = float((w.abs() @ h[: w.numel()].abs()).max())
            assert torch.allclose(accuracy.combine(blocks, w), direct, rtol=0, atol=64 * 2**-52 * scale)


def test_block_coefficients_reject_other_weights():
    with pytest.raises(ValueError, match="dyadic"):
        accuracy.block_coefficients(torch.tensor([0.1, 0.2, 0.3, 0.4], dtype=torch.float64))
    with pytest.raises(ValueError, match="power of two"):
        accuracy.block_coefficients(torch.ones(3, dtype=torch.float64))


def test_block_gradients_equal_the_losss_own_atq_gradient():
    """The benchmark's estimate equals ATQSACLoss.actor_loss's gradient with the library's sampler."""
    torch.manual_seed(0)
    actor, qvalue = make_actor(), make_qvalue()
    loss = ATQSACLoss(
        actor,
        qvalue,
        sampler=accuracy.FixedPointsSampler(estimator="qmc", max_level=2, base_level=1),
        num_qvalue_nets=2,
    )
    states = make_batch((8,)).select("observation")
    integrand = accuracy.ActorLossIntegrand("t", loss, states, "test", dim=2, chunk=8)
    M, b, seed = 5, 2, 7
    for trial in range(3):
        # the loss's own path: a real sampler (draws xi, then the points, from one generator)
        real = SobolNormalSampler(max_level=M, base_level=b, generator=torch.Generator().manual_seed(seed + trial))
        fixed = loss.sampler
        loss.sampler = real
        value, _ = loss.actor_loss(states)
        direct = torch.cat([x.reshape(-1) for x in torch.autograd.grad(value, integrand.params)]).double()
        loss.sampler = fixed
        # the same draw replayed: xi, then the full 2^(b+xi) point set, with the same generator
        gen = torch.Generator().manual_seed(seed + trial)
        xi = draw_level(M, b, generator=gen)
        assert xi == real.last_xi
        noise = scrambled_sobol_normal(2 ** (b + xi), 2, "owen", generator=gen)
        blocks = integrand.block_gradients(noise)
        w = two_level_weights(M, b, xi)
        via_blocks = accuracy.combine(blocks, w)
        # float32 network: each point's gradient is good to ~eps32 relative; the weights amplify
        scale = float(accuracy.block_coefficients(w).abs() @ blocks.norm(dim=1))
        # (measured: at most 0.3 eps32 * scale; allowed: 64)
        assert float((via_blocks - direct).norm()) <= 64 * EPS32 * scale


def test_trained_part_uses_the_online_recipes_checkpoint(online_sac_run):
    """--checkpoint <run dir>: the env comes from the checkpoint, the actor and critics are the
    checkpoint's weights (recipes.trained_models.load_loss), evaluated on fixed points."""
    args = acc.parse_args(["--checkpoint", str(online_sac_run), "--rollout-steps", "50", "--states", "4"])
    assert args.env == "InvertedPendulum-v5" and args.parts == ["toy", "random", "trained"]
    integrand = accuracy.build_integrand("trained", args, {}, gen_seed=0)
    saved = torch.load(online_sac_run / "checkpoints" / "step_000000000300" / "state.pt", weights_only=True)["loss"]
    loss = integrand.loss
    assert isinstance(loss.sampler, accuracy.FixedPointsSampler)
    for prefix, params in (
        ("actor_network_params", loss.actor_network_params),
        ("qvalue_network_params", loss.qvalue_network_params),
    ):
        for key, value in params.items(True, True):
            assert torch.equal(value.data, saved[".".join((prefix, *key))]), key
    assert torch.equal(loss.log_alpha.data, saved["log_alpha"])
    assert "online checkpoint" in integrand.description and "step 300" in integrand.description
    # the states are InvertedPendulum's; a gradient at the checkpoint's weights is finite and nonzero
    g = integrand.gradient_sum(torch.randn(4, 1, dtype=torch.float64))
    assert torch.isfinite(g).all() and float(g.abs().sum()) > 0


def test_trained_part_needs_a_recipe_checkpoint(online_sac_run, capsys):
    with pytest.raises(SystemExit):
        acc.parse_args(["--parts", "trained"])
    assert "the 'trained' part needs --checkpoint: a run of the online recipe" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        acc.parse_args(["--checkpoint", str(online_sac_run), "--env", "Hopper-v5"])
    assert "is for InvertedPendulum-v5" in capsys.readouterr().err
    assert acc.parse_args([]).parts == ["toy", "random"]


@pytest.mark.slow
def test_tiny_benchmark_run(tmp_path, online_sac_run):
    M, toy_reps = 4, 128
    out = acc.main(
        [
            "--out",
            str(tmp_path),
            "--max-level",
            str(M),
            "--replicates",
            "4",
            "--toy-replicates",
            str(toy_reps),
            "--groups",
            "2",
            "--ref-level",
            "7",
            "--ref-sets",
            "2",
            "--checkpoint",
            str(online_sac_run),
            "--states",
            "4",
            "--num-cells",
            "8",
            "--depth",
            "1",
            "--rollout-steps",
            "200",
        ]
    )
    for f in (
        "accuracy_toy.csv",
        "accuracy_random.csv",
        "accuracy_trained.csv",
        "slopes.csv",
        "equal_cost.csv",
        "accuracy_toy.png",
        "accuracy_random.png",
        "accuracy_trained.png",
    ):
        assert (tmp_path / f).stat().st_size > 0, f
    rows = {(r["part"], r["estimator"], r["points"], r["level_decay"], r["level"]): r for r in out["rows"]}
    for part in ("toy", "random", "trained"):
        # exact identities: G(M-1) is the 2^M-point rule itself (p_1 = 1), for Sobol' and iid points
        for decay in (1.0, 1.5):
            for two, one, fam in (("atq", "qmc", "owen"), ("atq", "qmc", "lms"), ("atq_mc", "mc", "iid")):
                x = rows[(part, two, fam, decay, M - 1)]["rmse"]
                y = rows[(part, one, fam, "", M)]["rmse"]
                assert math.isclose(x, y, rel_tol=1e-9), (part, two, fam, decay)
        # a single Owen-scrambled point is uniform, so I_1 is one normal draw: same law as MC-1
    toy = {k[1:]: v for k, v in rows.items() if k[0] == "toy"}
    # toy MC-n: ||error||^2 ~ (200 / n) chi^2_2 / 2: mean 200 / n, sd = mean; 5 standard errors
    for m in range(M + 1):
        mse = toy[("mc", "iid", "", m)]["rmse"] ** 2
        assert abs(mse * 2**m / 200.0 - 1) <= 5 / math.sqrt(toy_reps), m
    # toy two-level MC: E[G | xi] = I and the points are iid, so MSE = var_h * sum_k p_k ||w_k||^2 with
    # var_h = E||h(X) - I||^2 = 4 sigma^2 d = 200 (weights and p_k from the library); 5 standard errors
    from torchrl_atq.estimators import level_probabilities

    sq = accuracy.measure(
        accuracy.ToyIntegrand(),
        M,
        toy_reps,
        ["iid"],
        [1.0, 1.5],
        accuracy.ToyIntegrand().exact,
        torch.Generator().manual_seed(5),
    )
    for decay in (1.0, 1.5):
        for b in range(M):
            p = level_probabilities(M, b, decay)
            theory = 200.0 * sum(
                float(p[k - 1]) * float((estimator_weights("atq_mc", M, b, xi=k, level_decay=decay) ** 2).sum())
                for k in range(1, M - b + 1)
            )
            e = sq[("atq_mc", "iid", decay, b)]
            assert abs(float(e.mean()) - theory) <= 5 * float(e.std()) / math.sqrt(e.numel()), (decay, b)
    with open(tmp_path / "slopes.csv") as f:
        slopes = list(csv.DictReader(f))
    assert {s["estimator"] for s in slopes} == {"qmc", "mc", "atq", "atq_mc"}


def test_only_the_nested_scramble_on_a_checkpoint(tmp_path, online_sac_run, capsys):
    """``--scrambles owen`` (as the study's checkpoint measurements run it) prints and writes every table."""
    out = acc.main(
        ["--out", str(tmp_path), "--parts", "trained", "--checkpoint", str(online_sac_run), "--max-level", "3",
         "--replicates", "4", "--groups", "2", "--ref-level", "6", "--states", "4", "--rollout-steps", "200",
         "--scrambles", "owen", "--level-decays", "1", "--no-plot"]
    )  # fmt: skip
    printed = capsys.readouterr().out
    assert "| estimator | n or b | owen | iid |" in printed
    assert {r["points"] for r in out["rows"]} == {"owen", "iid"}
    assert (tmp_path / "accuracy_trained.csv").stat().st_size > 0


def test_slopes_csv_holds_theorem_1s_rates(tmp_path):
    """slopes.csv's fitted slopes of log2 RMSE on the toy integrand (Sec. 5.1) against Theorem 1: MC
    and plain scrambled Sobol' vs log2 n, the two-level rules vs b. The tolerance is four standard
    errors of the pooled slope, from the spread of the fits over the 8 independent replicate groups.

    * MC (iid): -1/2.
    * two-level MC (iid, r = 1): not a power of 2^b; the slope of the exact law
      ``MSE = var(h) 2^-b (M - b - 1.5 + 2^(1-M+b))`` (docs/results/toy_and_estimator_accuracy.md) fitted
      over the same b.
    * Owen-scrambled Sobol' (plain and ATQ): between the nested-scrambling rate on smooth integrands
      of the cube, -3/2, and the -1 (+eps) reported for it after the normal map."""
    M, groups = 9, 8
    acc.main(
        ["--out", str(tmp_path), "--parts", "toy", "--max-level", str(M), "--toy-replicates", "64",
         "--groups", str(groups), "--scrambles", "owen", "--level-decays", "1", "--no-plot"]
    )  # fmt: skip
    with open(tmp_path / "slopes.csv") as f:
        slopes = {(s["estimator"], s["points"]): s for s in csv.DictReader(f)}
    assert set(slopes) == {("mc", "iid"), ("qmc", "owen"), ("atq_mc", "iid"), ("atq", "owen")}

    def fit(s):
        assert int(s["groups"]) == groups
        return float(s["slope"]), 4 * float(s["group_std"]) / math.sqrt(groups)

    slope, tol = fit(slopes[("mc", "iid")])
    assert slopes[("mc", "iid")]["fit_over"] == f"log2 n in 3..{M}"
    assert abs(slope + 0.5) <= tol, (slope, tol)

    s = slopes[("atq_mc", "iid")]
    lo, hi = (int(v) for v in s["fit_over"].removeprefix("b in ").split(".."))
    bs = list(range(lo, hi + 1))
    law = [math.sqrt(2.0**-b * (M - b - 1.5 + 2.0 ** (1 - M + b))) for b in bs]
    slope, tol = fit(s)
    assert abs(slope - accuracy.fit_slope(bs, law)) <= tol, (slope, accuracy.fit_slope(bs, law), tol)
    assert s["theory"].startswith("-0.5 bound") and s["theory"].endswith(f"{accuracy.fit_slope(bs, law):.2f}")

    for key in (("qmc", "owen"), ("atq", "owen")):
        slope, tol = fit(slopes[key])
        assert -1.5 - tol <= slope <= -1.0 + tol, (key, slope, tol)
