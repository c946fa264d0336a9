"""The toy experiment (sota_scripts/toy.py) at a tiny size, checked against exact statistics.

Tolerances are 5 standard errors of the quantity tested, with the standard deviation computed
from the law of the estimator (not from the run), so a correct implementation fails with
probability below ~1e-6 per check; the seeds are fixed, so the outcome is deterministic.
"""

from __future__ import annotations

import math
import pathlib

import pytest
import torch
from conf_dirs import TOY_CONF

from torchrl_atq.analysis import toy
from torchrl_atq.estimators import (
    expected_evaluated_points,
    expected_sample_size,
    level_probabilities,
    two_level_weights,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]
Z = 5.0  # standard errors allowed


def _cfg(tmp_path, *overrides):
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(TOY_CONF), version_base="1.3"):
        return compose("toy", overrides=[f"out_dir={tmp_path}", *overrides])


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("toy")
    cfg = _cfg(out, "steps=20", "seeds=[0,1]", "rmse_replicates=8", "plot=false")
    runs, rows = toy.run(cfg)
    return cfg, {r.name: r for r in runs}, {r["estimator"]: r for r in rows}


def _size_moments(M: int, b: int) -> tuple[float, float, float, float]:
    """Mean and variance of the drawn size 2^(b+xi) and of the evaluated count, xi ~ eq. 10."""
    p = level_probabilities(M, b)  # the law itself is checked against eq. 10 below
    sizes = torch.tensor([2.0 ** (b + k) for k in range(1, M - b + 1)], dtype=torch.float64)
    evaluated = torch.tensor(
        [float((two_level_weights(M, b, k) != 0).sum()) for k in range(1, M - b + 1)], dtype=torch.float64
    )
    mean_s, mean_e = float((p * sizes).sum()), float((p * evaluated).sum())
    var_s = float((p * sizes**2).sum()) - mean_s**2
    var_e = float((p * evaluated**2).sum()) - mean_e**2
    return mean_s, var_s, mean_e, var_e


def test_level_law_is_eq_10():
    M, b = 6, 4
    p = level_probabilities(M, b).tolist()
    assert p == [2.0**-k for k in range(1, M - b)] + [2.0 ** -(M - b - 1)]


def test_atq_mean_sample_count(tiny_run):
    cfg, runs, rows = tiny_run
    spec = cfg.estimators["ATQ G(4), M=6"]
    M, b = int(spec.max_level), int(spec.base_level)
    mean_s, var_s, mean_e, var_e = _size_moments(M, b)
    # the paper's closed form (M - b + 1) 2^b = 48, and the library agrees with it
    assert mean_s == (M - b + 1) * 2**b == expected_sample_size(M, b) == 48
    assert mean_e == expected_evaluated_points(M, b) == 40  # xi = 1 drops the 16 base points
    assert var_s == 256.0  # 32 or 64 points with probability 1/2 each
    run = runs["ATQ G(4), M=6"]
    k = len(run.drawn)
    assert k == cfg.steps * len(cfg.seeds) * cfg.rmse_replicates
    assert abs(sum(run.drawn) / k - mean_s) <= Z * math.sqrt(var_s / k)
    assert abs(sum(run.evaluated) / k - mean_e) <= Z * math.sqrt(var_e / k)
    assert set(run.drawn) <= {32, 64}
    assert rows["ATQ G(4), M=6"]["drawn_expected"] == 48.0


def test_mc_rmse_matches_exact_law(tiny_run):
    """MC-n error: 2 sigma mean(X_i), ||.||^2 ~ (4 sigma^2 / n) chi^2_d: mean 4 sigma^2 d / n, sd = mean sqrt(2/d)."""
    cfg, runs, _ = tiny_run
    d, sigma = 2, float(cfg.sigma)
    for name, n in (("SAC (MC-1)", 1), ("MC-50", 50)):
        sq = torch.stack(runs[name].sq_err).flatten()
        mean = 4 * sigma**2 * d / n
        sd = mean * math.sqrt(2 / d)
        assert abs(float(sq.mean()) - mean) <= Z * sd / math.sqrt(sq.numel()), name
        assert all(x == n for x in runs[name].drawn)


def _cell_moments(depth: int) -> tuple[list[float], list[float]]:
    """``E[z]`` and ``E[z^2]`` of ``z = Phi^-1(U)``, ``U`` uniform on each cell ``[j, j + 1) / 2^depth``: the
    normal's partial moments, ``int_a^b z phi = phi(a) - phi(b)`` and ``int_a^b z^2 phi = Phi(b) - Phi(a) + a phi(a)
    - b phi(b)``, over the cell's probability."""
    n = 2**depth
    edges = torch.special.ndtri(torch.arange(n + 1, dtype=torch.float64) / n)
    pdf = torch.exp(-0.5 * edges**2) / math.sqrt(2 * math.pi)
    z_pdf = torch.where(torch.isfinite(edges), edges * pdf, torch.zeros_like(edges))
    return ((pdf[:-1] - pdf[1:]) * n).tolist(), (1.0 + (z_pdf[:-1] - z_pdf[1:]) * n).tolist()


def _nested_scrambled_variance(cells: list[int], coeffs: list[float], depth: int) -> float:
    """``Var(sum_i a_i Phi^-1(u_i))`` for one coordinate of points whose unscrambled first ``depth`` binary digits
    are ``cells`` (distinct), under nested uniform scrambling: at each node of the digit tree the two subtrees
    swap with probability 1/2, independently, and each point is then uniform in its cell."""
    import functools

    m1, m2 = _cell_moments(depth)
    coeff = dict(zip(cells, coeffs, strict=True))
    assert len(coeff) == len(cells)

    @functools.cache
    def moments(level, orig, target):  # E[S], E[S^2] of the points under node `orig`, placed at node `target`
        if level == depth:
            a = coeff.get(orig, 0.0)
            return a * m1[target], a * a * m2[target]
        out = []
        for swap in (0, 1):
            x = moments(level + 1, 2 * orig, 2 * target + swap)
            y = moments(level + 1, 2 * orig + 1, 2 * target + 1 - swap)
            out.append((x[0] + y[0], x[1] + y[1] + 2 * x[0] * y[0]))
        return (out[0][0] + out[1][0]) / 2, (out[0][1] + out[1][1]) / 2

    mean, second = moments(0, 0, 0)
    return second - mean**2


def _eq9_weights(M: int, b: int, xi: int, p: float) -> torch.Tensor:
    """G(b) = I_{2^b} + (I_{2^(b+xi)} - I_{2^(b+xi-1)}) / p_xi as weights on the first 2^M points."""

    def mean_of_first(n):
        return torch.cat([torch.full((n,), 1.0 / n), torch.zeros(2**M - n)]).double()

    return mean_of_first(2**b) + (mean_of_first(2 ** (b + xi)) - mean_of_first(2 ** (b + xi - 1))) / p


def _error_variance_from_the_law(name: str, sigma: float) -> torch.Tensor:
    """Per coordinate, the variance of G - grad J. On the toy, grad_phi Q~(phi + sigma x) = -2 (phi - 1) - 2 sigma x,
    so with weights summing to 1 the error is -2 sigma sum_i w_i x_i: iid normals give 4 sigma^2 E_xi ||w||^2;
    Sobol' normals the nested-scrambled variance of each coordinate's first 2^M points (torch's unscrambled
    Sobol' digits; the Gray-code order permutes points only within the dyadic blocks the weights are constant on)."""
    M, b = (6, 4) if name != "QMC-64" else (6, 6)
    law = [(1.0, torch.full((64,), 1 / 64, dtype=torch.float64))] if name == "QMC-64" else []
    if not law:  # eq. 10 at M - b = 2: p_1 = 1/2, and the truncation keeps p_2 = 2^-(M-b-1) = 1/2
        law = [(0.5, _eq9_weights(M, b, 1, 0.5)), (0.5, _eq9_weights(M, b, 2, 0.5))]
    assert all(abs(float(w.sum()) - 1) < 1e-12 for _, w in law)
    if name.startswith("two-level MC"):
        return torch.full((2,), 4 * sigma**2 * sum(p * float((w**2).sum()) for p, w in law), dtype=torch.float64)
    u = torch.quasirandom.SobolEngine(2, scramble=False).draw(2**M, dtype=torch.float64)
    cells = (u * 2**M).floor().long()
    return torch.tensor(
        [
            4 * sigma**2 * sum(p * _nested_scrambled_variance(cells[:, c].tolist(), w.tolist(), M) for p, w in law)
            for c in range(2)
        ],
        dtype=torch.float64,
    )


@pytest.mark.parametrize("name", ["ATQ G(4), M=6", "QMC-64", "two-level MC G^MC(4), M=6"])
def test_estimators_are_unbiased(name):
    """E[G] = -2 (phi - 1): the mean error of K estimates is within 5 standard errors of 0, the standard error
    from the estimator's law; and the errors' sample variance fits that law (chi-square, level 1e-6)."""
    from scipy import stats

    spec = dict(_cfg("unused").estimators[name])
    sampler = toy.make_sampler(spec, 2, torch.Generator().manual_seed(123))
    phi, sigma, K = torch.tensor([-4.0, 6.0], dtype=torch.float64), 5.0, 300
    errs = torch.stack([toy.estimate_gradient(sampler, phi, sigma) - toy.exact_gradient(phi) for _ in range(K)])
    var = _error_variance_from_the_law(name, sigma)
    assert bool((errs.mean(0).abs() <= Z * (var / K).sqrt()).all()), (errs.mean(0), var)
    # near-normal errors (every level of these laws has the same variance), so (K-1) s^2 / var ~ chi^2_{K-1}
    ratio = (K - 1) * errs.var(0) / var
    low, high = stats.chi2.ppf([0.5e-6, 1 - 0.5e-6], K - 1)
    assert bool(((ratio > low) & (ratio < high)).all()), (errs.var(0), var)


def test_exact_gradient_is_the_derivative_of_J():
    """J(phi) = E[Q~(phi + sigma X)] = -||phi - 1||^2 - d sigma^2 + 50; autograd of it is -2 (phi - 1)."""
    phi = torch.tensor([0.3, -2.0], dtype=torch.float64, requires_grad=True)
    J = -((phi - 1) ** 2).sum() - 2 * 25.0 + 50
    (g,) = torch.autograd.grad(J, phi)
    assert torch.allclose(g, toy.exact_gradient(phi.detach()))


def test_outputs_and_plots(tmp_path):
    cfg = _cfg(tmp_path, "steps=3", "seeds=[0]", "rmse_replicates=1", "plot=true")
    _, rows = toy.run(cfg)
    assert {r["estimator"] for r in rows} == set(cfg.estimators)
    for f in ("toy_paths.png", "toy_rmse.png", "toy_summary.csv", "toy_rmse.csv"):
        assert (tmp_path / f).stat().st_size > 0
