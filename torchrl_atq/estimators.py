"""The level law and the per-point weights of every policy-gradient estimator.

Every estimator used in this project is a weighted sum ``G = sum_i w_i h(x_i)`` over the first
``n`` points ``x_1..x_n`` of one point set (randomized Sobol' normals or iid normals). This module
only computes ``n`` and the weights ``w``; where the points come from is
:mod:`torchrl_atq.qmc`'s job and :class:`~torchrl_atq.sampler.SobolNormalSampler`'s.

The two-level estimator (ATQ paper, eq. 9)::

    G(b) = I_{2^b} + (1 / p_xi) (I_{2^(b+xi)} - I_{2^(b+xi-1)}),   xi in {1, ..., M-b},

with ``I_n`` the mean of ``h`` over the first ``n`` points, is unbiased for ``I_{2^M}`` whatever
the law of ``xi`` as long as every ``p_k > 0``. The paper's law (eq. 10) is the truncated
geometric ``p_k = 2^-k`` (k < M-b), ``p_{M-b} = 2^-(M-b-1)``; ``level_decay`` ``r`` generalises the
ratio to ``q = 2^-r``.

Estimator kinds, by name:

=================== =================================================================
``"atq"``           eq. 9 on randomized (nested-scrambled) Sobol' normals
``"atq_mc"``        eq. 12: the same weights on iid normals
``"qmc"``           plain mean over ``2^b`` randomized Sobol' normals (Arnold et al.)
``"mc"``            plain mean over ``2^b`` iid normals shared by the whole batch
``"stochastic_qmc"`` the stochastic level alone: eq. 9 with ``b`` fixed at 0, Sobol' normals
``"sac"``           one independent normal per state: exactly TorchRL's ``SACLoss``
=================== =================================================================
"""

from __future__ import annotations

import functools
import math

import torch

from torchrl_atq._checks import as_int

__all__ = [
    "ESTIMATORS",
    "TWO_LEVEL_ESTIMATORS",
    "SOBOL_ESTIMATORS",
    "ONE_LEVEL_ESTIMATORS",
    "check_estimator",
    "check_levels",
    "check_level_decay",
    "effective_base_level",
    "level_probabilities",
    "draw_level",
    "two_level_weights",
    "estimator_weights",
    "expected_sample_size",
    "expected_evaluated_points",
]

ESTIMATORS = ("atq", "atq_mc", "qmc", "mc", "stochastic_qmc", "sac")
TWO_LEVEL_ESTIMATORS = frozenset({"atq", "atq_mc", "stochastic_qmc"})
SOBOL_ESTIMATORS = frozenset({"atq", "qmc", "stochastic_qmc"})
#: kinds with one level of ``2^b`` points: ``b = M`` is allowed (plain QMC with ``2^M`` points is the
#: ``I_{2^M}`` that the two-level kinds are unbiased for)
ONE_LEVEL_ESTIMATORS = frozenset({"qmc", "mc", "sac"})
#: largest supported max level: 2^30 points is the Sobol' construction's limit
MAX_LEVEL_LIMIT = 30


def check_estimator(estimator: str) -> str:
    """Return ``estimator`` if it is a known kind, else raise a ``ValueError`` listing the kinds."""
    if estimator not in ESTIMATORS:
        raise ValueError(f"Unknown estimator {estimator!r}; accepted: {', '.join(map(repr, ESTIMATORS))}.")
    return estimator


def check_levels(max_level: int, base_level: int, estimator: str | None = None) -> tuple[int, int]:
    """Validate ``1 <= max_level <= 30`` and the base level; return both as ints.

    Two-level kinds (and ``estimator=None``) need ``0 <= b < M``: the stochastic level draws
    ``xi`` from ``1..M-b``. The one-level kinds (``"qmc"``, ``"mc"``, ``"sac"``) also accept
    ``b = M``: plain QMC with ``2^M`` points is exactly the ``I_{2^M}`` that ATQ is unbiased for.

    Examples:
        >>> check_levels(5, 5, "qmc")
        (5, 5)
        >>> check_levels(5, 5, "atq")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: base_level (b) must satisfy 0 <= b < max_level (M=5) for estimator 'atq', got b=5 (b = M is ...).
    """
    max_level = as_int(max_level, "max_level (M)")
    base_level = as_int(base_level, "base_level (b)")
    if not 1 <= max_level <= MAX_LEVEL_LIMIT:
        raise ValueError(f"max_level (M) must satisfy 1 <= M <= {MAX_LEVEL_LIMIT}, got {max_level}.")
    one_level = estimator is not None and check_estimator(estimator) in ONE_LEVEL_ESTIMATORS
    top = max_level if one_level else max_level - 1
    if not 0 <= base_level <= top:
        bound = "<=" if one_level else "<"
        kind = f" for estimator {estimator!r}" if estimator is not None else ""
        hint = ""
        if estimator is not None and not one_level:
            hint = f" (b = M is accepted only by the one-level kinds {sorted(ONE_LEVEL_ESTIMATORS)})"
        raise ValueError(
            f"base_level (b) must satisfy 0 <= b {bound} max_level (M={max_level}){kind}, got b={base_level}{hint}."
        )
    return max_level, base_level


def check_level_decay(level_decay: float) -> float:
    """Validate the level-law ratio exponent ``r``: finite and ``> 0``; return it as a float."""
    level_decay = float(level_decay)
    if not math.isfinite(level_decay) or level_decay <= 0:
        raise ValueError(f"level_decay (r) must be a finite number > 0, got {level_decay}.")
    return level_decay


def effective_base_level(estimator: str, base_level: int) -> int:
    """The base level an estimator actually uses: 0 for ``"stochastic_qmc"``, ``base_level`` otherwise."""
    check_estimator(estimator)
    return 0 if estimator == "stochastic_qmc" else base_level


def level_probabilities(max_level: int, base_level: int, level_decay: float = 1.0) -> torch.Tensor:
    """Law of the stochastic level ``xi`` on ``{1, ..., M-b}`` (eq. 10), as a float64 tensor.

    ``p_k = (1 - q) q^(k-1)`` for ``k < M-b`` and the tail mass ``p_{M-b} = q^(M-b-1)``, with
    ``q = 2^-level_decay``. For ``level_decay = 1`` this is eq. 10: ``p_k = 2^-k``,
    ``p_{M-b} = 2^-(M-b-1)``.

    Examples:
        >>> level_probabilities(6, 4)
        tensor([0.5000, 0.5000], dtype=torch.float64)
        >>> level_probabilities(10, 6).tolist()
        [0.5, 0.25, 0.125, 0.125]
    """
    max_level, base_level = check_levels(max_level, base_level)
    return _level_law(max_level, base_level, check_level_decay(level_decay)).clone()


@functools.lru_cache(maxsize=256)
def _level_law(max_level: int, base_level: int, level_decay: float) -> torch.Tensor:
    """:func:`level_probabilities` of checked arguments, computed once per ``(M, b, decay)`` (read-only:
    :func:`draw_level` and :func:`two_level_weights` read it every update)."""
    levels = max_level - base_level
    q = 2.0**-level_decay
    k = torch.arange(1, levels + 1, dtype=torch.float64)
    p = (1.0 - q) * q ** (k - 1)
    p[-1] = q ** (levels - 1)
    return p


def draw_level(
    max_level: int,
    base_level: int,
    level_decay: float = 1.0,
    generator: torch.Generator | None = None,
) -> int:
    """Draw ``xi`` from :func:`level_probabilities` (on the CPU); returns a Python int in ``1..M-b``.

    Examples:
        >>> draw_level(6, 5)  # only one level left
        1
    """
    max_level, base_level = check_levels(max_level, base_level)
    p = _level_law(max_level, base_level, check_level_decay(level_decay))
    if p.numel() == 1:
        return 1
    return int(torch.multinomial(p, 1, generator=generator).item()) + 1


def two_level_weights(max_level: int, base_level: int, xi: int, level_decay: float = 1.0) -> torch.Tensor:
    """Per-point weights ``w`` of eq. 9 for a drawn ``xi``: ``G = sum_i w_i h(x_i)``, float64, length ``2^(b+xi)``.

    With ``n = 2^(b+xi)`` and ``c = 1 / (p_xi n)``: the first ``2^b`` points weigh ``2^-b - c``, the
    points ``2^b .. n/2 - 1`` weigh ``-c`` and the last ``n/2`` weigh ``+c``. For ``level_decay = 1``
    and ``xi < M-b`` the base level cancels exactly (its weights are 0.0); it survives only at the
    truncation ``xi = M-b``.

    Examples:
        >>> two_level_weights(3, 1, 1)  # xi = 1 < M-b: the base level cancels
        tensor([0.0000, 0.0000, 0.5000, 0.5000], dtype=torch.float64)
        >>> two_level_weights(3, 1, 2)  # truncation: p = 1/2, n = 8
        tensor([ 0.2500,  0.2500, -0.2500, -0.2500,  0.2500,  0.2500,  0.2500,  0.2500],
               dtype=torch.float64)
    """
    max_level, base_level = check_levels(max_level, base_level)
    xi = as_int(xi, "xi")
    if not 1 <= xi <= max_level - base_level:
        raise ValueError(f"xi must be in 1..M-b = 1..{max_level - base_level}, got {xi}.")
    p = float(_level_law(max_level, base_level, check_level_decay(level_decay))[xi - 1])
    n = 2 ** (base_level + xi)
    base = 2**base_level
    c = 1.0 / (p * n)
    w = torch.full((n,), -c, dtype=torch.float64)
    w[n // 2 :] = c
    w[:base] += 1.0 / base
    return w


def estimator_weights(
    estimator: str,
    max_level: int,
    base_level: int,
    xi: int | None = None,
    level_decay: float = 1.0,
) -> torch.Tensor:
    """Weights of the first ``n`` points for any estimator kind (float64, in point order).

    Two-level kinds need ``xi`` (drawn with :func:`draw_level` at the
    :func:`effective_base_level`); ``"qmc"``/``"mc"`` give ``2^b`` equal weights; ``"sac"`` one
    point of weight 1 (per state: the noise is not shared).

    Examples:
        >>> estimator_weights("qmc", 10, 2)
        tensor([0.2500, 0.2500, 0.2500, 0.2500], dtype=torch.float64)
        >>> estimator_weights("stochastic_qmc", 3, 2, xi=1).tolist()  # b is forced to 0
        [0.0, 1.0]
    """
    max_level, base_level = check_levels(max_level, base_level, estimator)
    if estimator == "sac":
        return torch.ones(1, dtype=torch.float64)
    if estimator in ("qmc", "mc"):
        n = 2**base_level
        return torch.full((n,), 1.0 / n, dtype=torch.float64)
    if xi is None:
        raise ValueError(f"estimator {estimator!r} is two-level: pass the drawn level xi.")
    return two_level_weights(max_level, effective_base_level(estimator, base_level), xi, level_decay)


def expected_sample_size(max_level: int, base_level: int, level_decay: float = 1.0, estimator: str = "atq") -> float:
    """Mean size ``E[2^(b+xi)]`` of the point set drawn per update (the paper's sample size).

    ``(M-b+1) 2^b`` for the paper's law (``level_decay = 1``). ``2^b`` for ``"qmc"``/``"mc"``, 1 for
    ``"sac"`` (per state).

    Examples:
        >>> expected_sample_size(6, 4)  # the paper's toy: 48
        48.0
    """
    max_level, base_level = check_levels(max_level, base_level, estimator)
    if estimator == "sac":
        return 1.0
    if estimator in ("qmc", "mc"):
        return float(2**base_level)
    b = effective_base_level(estimator, base_level)
    p = level_probabilities(max_level, b, level_decay)
    sizes = 2.0 ** (b + torch.arange(1, p.numel() + 1, dtype=torch.float64))
    return float((p * sizes).sum())


def expected_evaluated_points(
    max_level: int, base_level: int, level_decay: float = 1.0, estimator: str = "atq"
) -> float:
    """Mean number of points with a non-zero weight (those the loss actually evaluates).

    Smaller than :func:`expected_sample_size` when the base level cancels: for ``level_decay = 1``
    it is ``(M-b+1) 2^b - 2^b (1 - 2^-(M-b-1))``.

    Examples:
        >>> expected_evaluated_points(6, 4)  # 48 drawn on average, 40 evaluated
        40.0
    """
    max_level, base_level = check_levels(max_level, base_level, estimator)
    if estimator not in TWO_LEVEL_ESTIMATORS:
        return expected_sample_size(max_level, base_level, level_decay, estimator)
    b = effective_base_level(estimator, base_level)
    p = level_probabilities(max_level, b, level_decay)
    total = 0.0
    for xi in range(1, p.numel() + 1):
        w = two_level_weights(max_level, b, xi, level_decay)
        total += float(p[xi - 1]) * int((w != 0).sum())
    return total
