"""Randomized Sobol' points: stratification, nesting, uniformity, Owen vs linear scrambles, normal map."""

from __future__ import annotations

import math

import pytest
import torch
from scipy import stats

from torchrl_atq.qmc import (
    SCRAMBLES,
    SOBOL_DIGITS,
    scrambled_sobol,
    scrambled_sobol_normal,
    sobol_digits,
    uniform_to_normal,
)

RANDOMIZED = [s for s in SCRAMBLES if s != "none"]


def _gen(seed=0):
    return torch.Generator().manual_seed(seed)


def _one_per_stratum(u: torch.Tensor, n_strata: int) -> bool:
    cells = torch.floor(u.double() * n_strata).long()
    expected = torch.arange(n_strata)
    return all(torch.equal(torch.sort(cells[:, j]).values, expected) for j in range(u.shape[1]))


@pytest.mark.parametrize("scramble", SCRAMBLES)
@pytest.mark.parametrize("m", [0, 1, 4, 10])
def test_one_point_per_1d_stratum(scramble, m):
    u = scrambled_sobol(2**m, 7, scramble=scramble, generator=_gen(m))
    assert u.shape == (2**m, 7) and u.dtype == torch.float64
    assert bool(((u > 0) & (u < 1)).all())
    assert _one_per_stratum(u, 2**m)


@pytest.mark.parametrize("scramble", SCRAMBLES)
def test_prefixes_are_nets(scramble):
    # The first two Sobol' coordinates form a (0, m, 2)-net: every elementary box of volume
    # 2^-m holds exactly one point. This must hold for every prefix 2^k of one draw.
    u = scrambled_sobol(2**9, 2, scramble=scramble, generator=_gen(3))
    for k in range(10):
        pre = u[: 2**k]
        for i in range(k + 1):
            cx = torch.floor(pre[:, 0] * 2**i).long()
            cy = torch.floor(pre[:, 1] * 2 ** (k - i)).long()
            cell = cx * 2 ** (k - i) + cy
            assert torch.equal(torch.sort(cell).values, torch.arange(2**k)), (k, i)
        assert _one_per_stratum(u[: 2**k], 2**k)


@pytest.mark.parametrize("scramble", RANDOMIZED)
def test_marginals_uniform(scramble):
    # Each point of a randomized net is uniform on the cube: point 5's first coordinate over
    # 1500 independent draws passes a KS test at level 1e-4 (fixed seed).
    g = _gen(11)
    draws = torch.stack([scrambled_sobol(8, 2, scramble=scramble, generator=g)[5] for _ in range(1500)])
    for j in range(2):
        assert stats.kstest(draws[:, j].numpy(), "uniform").pvalue > 1e-4


def _linearity_violations(u: torch.Tensor) -> float:
    """Fraction of (a, b) with x_a ^ x_b ^ x_(a^b) ^ x_0 != 0 in the SOBOL_DIGITS leading digits."""
    d = sobol_digits(u, SOBOL_DIGITS)
    n = d.shape[0]
    a = torch.arange(n).view(-1, 1).expand(n, n)
    b = torch.arange(n).view(1, -1).expand(n, n)
    rel = d[a] ^ d[b] ^ d[a ^ b] ^ d[0]
    return float((rel != 0).any(-1).double().mean())


def test_owen_is_nested_not_linear():
    # A linear matrix scramble + digital shift keeps the point set an affine digital net:
    # x_a + x_b + x_(a xor b) + x_0 = 0 (digit-wise mod 2) for all a, b. Owen's nested scramble
    # applies a different permutation under every node of the digit tree and breaks it.
    for scramble in ("none", "shift", "lms"):
        assert _linearity_violations(scrambled_sobol(64, 3, scramble=scramble, generator=_gen(2))) == 0.0
    frac = _linearity_violations(scrambled_sobol(64, 3, scramble="owen", generator=_gen(2)))
    # pairs with a, b, a^b, 0 all distinct need lower-level flips to agree: they almost never do
    assert frac > 0.5


def test_owen_lower_digits_depend_on_prefix():
    # Nested scrambling: two points whose first digit differs get independent flips at digit 2.
    # Over many draws, the digit-2 flip of point 0 and of point 1 (different first digits)
    # agree about half the time (independent), while a digital shift makes them always agree.
    g = _gen(5)
    base = sobol_digits(scrambled_sobol(2, 1, scramble="none"), 2)[:, 0]
    agree = {"owen": 0, "shift": 0}
    trials = 400
    for _ in range(trials):
        for s in agree:
            d = sobol_digits(scrambled_sobol(2, 1, scramble=s, generator=g), 2)[:, 0]
            flips = (d ^ base) & 1  # second digit flip
            agree[s] += int(flips[0] == flips[1])
    assert agree["shift"] == trials
    # Binomial(400, 1/2): 5 sigma = 50
    assert abs(agree["owen"] - trials / 2) < 5 * math.sqrt(trials / 4)


def test_reproducible_and_fresh():
    a = scrambled_sobol(64, 4, generator=_gen(7))
    b = scrambled_sobol(64, 4, generator=_gen(7))
    g = _gen(7)
    c1, c2 = scrambled_sobol(64, 4, generator=g), scrambled_sobol(64, 4, generator=g)
    assert torch.equal(a, b)
    assert not torch.equal(c1, c2)


def test_large_sizes():
    u = scrambled_sobol(2**20, 1, generator=_gen(1))
    assert _one_per_stratum(u, 2**20)
    v = scrambled_sobol(2**6, 1000, generator=_gen(1))
    assert v.shape == (64, 1000) and _one_per_stratum(v, 64)
    w = scrambled_sobol(2**12, 1111, scramble="lms", generator=_gen(1), dtype=torch.float32)
    assert w.dtype == torch.float32 and bool(((w > 0) & (w < 1)).all())


def test_owen_rqmc_variance_beats_mc():
    # For a smooth integrand the Owen-scrambled net's variance decays like n^-3 (Owen 1997),
    # MC's like n^-1: at n = 256 the variance ratio must be far below 1 (the test asks for < 1/50).
    def f(u):
        return torch.exp(u.sum(-1))

    g = _gen(9)
    reps = 200
    qmc = torch.stack([f(scrambled_sobol(256, 2, generator=g)).mean() for _ in range(reps)])
    mc = torch.stack([f(torch.rand(256, 2, generator=g, dtype=torch.float64)).mean() for _ in range(reps)])
    exact = (math.e - 1) ** 2
    assert abs(float(qmc.mean()) - exact) < 5 * float(qmc.std()) / math.sqrt(reps)
    assert float(qmc.var()) < float(mc.var()) / 50


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_normal_map_never_infinite(dtype):
    g = _gen(4)
    zmax = 0.0
    for scramble in SCRAMBLES:
        for _ in range(20):
            z = scrambled_sobol_normal(1024, 5, scramble=scramble, generator=g, dtype=dtype)
            assert z.dtype == dtype and bool(torch.isfinite(z).all())
            zmax = max(zmax, float(z.abs().max()))
    assert zmax < 8.3
    extremes = uniform_to_normal(torch.tensor([0.0, 1.0, 1e-300, 1 - 1e-17], dtype=torch.float64))
    assert bool(torch.isfinite(extremes).all())
    # float32 inputs that round to exactly 1.0 still map to a finite value
    assert torch.isfinite(uniform_to_normal(torch.ones(3, dtype=torch.float32))).all()


def test_normal_moments():
    z = scrambled_sobol_normal(2**14, 3, generator=_gen(0))
    assert torch.allclose(z.mean(0), torch.zeros(3, dtype=torch.float64), atol=1e-3)
    assert torch.allclose(z.var(0), torch.ones(3, dtype=torch.float64), atol=1e-2)


@pytest.mark.parametrize(
    "kwargs, err, match",
    [
        ({"n": 6, "dim": 2}, ValueError, "not a power of two"),
        ({"n": 0, "dim": 2}, ValueError, "n must be in"),
        ({"n": 8, "dim": 0}, ValueError, "dim must be in"),
        ({"n": 8.0, "dim": 2}, TypeError, "n must be an integer"),
        ({"n": 8, "dim": 2, "scramble": "random"}, ValueError, "accepted: 'owen'"),
        ({"n": 8, "dim": 2, "dtype": torch.int64}, TypeError, "floating dtype"),
    ],
)
def test_bad_arguments(kwargs, err, match):
    with pytest.raises(err, match=match):
        scrambled_sobol(**kwargs)


def test_non_power_of_two_when_allowed():
    u = scrambled_sobol(6, 2, strict=False, generator=_gen(0))
    assert u.shape == (6, 2)
    with pytest.raises(TypeError):
        uniform_to_normal(torch.tensor([1, 2]))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda():
    g = torch.Generator(device="cuda").manual_seed(0)
    u = scrambled_sobol(1024, 6, generator=g)
    assert u.device.type == "cuda" and _one_per_stratum(u.cpu(), 1024)


@pytest.mark.parametrize("dim", [1, 7, 1111])
def test_none_is_torch_sobol_engine(dim):
    # scramble="none" is torch's own unscrambled Sobol' sequence: SobolEngine draws in Gray-code
    # order (its point k is this library's point k ^ (k >> 1)) and stores x 2^-30, this library x 2^-30 + 2^-53.
    # Compared in float64 (SobolEngine.draw defaults to float32, which would round the digits).
    n = 256
    ours = scrambled_sobol(n, dim, scramble="none")
    engine = torch.quasirandom.SobolEngine(dim, scramble=False).draw(n, dtype=torch.float64)
    assert torch.equal(ours[:2] - 2.0**-53, engine[:2])  # the first points: same order
    k = torch.arange(n)
    assert torch.equal(ours[k ^ (k >> 1)] - 2.0**-53, engine)
    assert torch.equal(sobol_digits(ours[k ^ (k >> 1)]), (engine * 2.0**SOBOL_DIGITS).long())
