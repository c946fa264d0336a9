"""Measuring the accuracy of the policy-gradient estimators: the integrands, the point sets and the
RMSE against a reference, as ``benchmarks/estimator_accuracy.py`` (its docstring has the method in
full) and ``benchmarks/precision_accuracy.py`` report them.

Every estimator of :mod:`torchrl_atq.estimators` is a weighted sum over the first ``n`` points of one
point set, with weights constant on dyadic blocks: :func:`block_slices`, :func:`block_coefficients`
and :func:`combine` turn the block sums of one ``2^M``-point set into every estimator's estimate.
The integrands are :class:`ToyIntegrand` (Sec. 5.1's toy, exact reference) and
:class:`ActorLossIntegrand` (``ATQSACLoss``'s actor-loss gradient w.r.t. the actor parameters, at
random or trained networks); :func:`reference` is the high-level QMC reference, :func:`measure` the
squared errors of every estimator, :func:`slopes_for` / :func:`equal_cost` the derived tables.

Examples:
    >>> [(s.start, s.stop) for s in block_slices(3)]
    [(0, 1), (1, 2), (2, 4), (4, 8)]
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDict

from torchrl_atq.estimators import (
    estimator_weights,
    expected_evaluated_points,
    expected_sample_size,
    level_probabilities,
)
from torchrl_atq.loss import ATQSACLoss, reparameterize_at
from torchrl_atq.sampler import SobolNormalSampler

#: point families: the three randomizations of the Sobol' points, and iid normals
SOBOL_FAMILIES = ("owen", "lms", "shift")
PARTS = ("toy", "random", "trained")


# ----------------------------------------------------------------------------- points and weights
def draw_point_set(family: str, level: int, dim: int, generator: torch.Generator) -> torch.Tensor:
    """``2^level`` normals from the library's sampler: a randomized Sobol' set, or iid (``"iid"``)."""
    estimator = "mc" if family == "iid" else "qmc"
    scramble = "owen" if family == "iid" else family
    sampler = SobolNormalSampler(
        dim,
        estimator=estimator,
        scramble=scramble,
        max_level=level + 1,
        base_level=level,
        generator=generator,
        dtype=torch.float64,
    )
    noise, _ = sampler.sample()
    return noise


def block_slices(level: int) -> list[slice]:
    """Dyadic blocks of ``0..2^level - 1``: ``{0}, [1, 2), [2, 4), ..., [2^(level-1), 2^level)``."""
    return [slice(0, 1)] + [slice(2 ** (j - 1), 2**j) for j in range(1, level + 1)]


def block_coefficients(weights: torch.Tensor) -> torch.Tensor:
    """Coefficients ``c_j`` with ``w = c_j`` on dyadic block ``j``; raises if ``w`` is not blockwise constant."""
    n = weights.numel()
    if n & (n - 1):
        raise ValueError(f"weights of length {n}: not a power of two.")
    coeffs = []
    for sl in block_slices(n.bit_length() - 1):
        block = weights[sl]
        if not bool((block == block[0]).all()):
            raise ValueError("weight vector is not constant on the dyadic blocks; cannot use block sums.")
        coeffs.append(float(block[0]))
    return torch.tensor(coeffs, dtype=torch.float64)


def combine(blocks: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """``sum_i w_i h(x_i)`` from the block sums ``blocks [>= k+1, P]`` of a set of ``>= 2^k`` points."""
    c = block_coefficients(weights)
    return c @ blocks[: c.numel()]


# ----------------------------------------------------------------------------- integrands
class ToyIntegrand:
    """``h(x) = grad_phi Q~(phi + sigma x)`` of Sec. 5.1 (autograd through ``reparameterize_at``)."""

    name = "toy"

    def __init__(self, phi=(-4.0, 6.0), sigma: float = 5.0) -> None:
        self.phi = torch.tensor(phi, dtype=torch.float64)
        self.sigma = float(sigma)
        self.dim = self.phi.numel()
        self.exact = -2.0 * (self.phi - 1.0)
        self.description = f"toy Q~ = -||a-1||^2 + 50, sigma={sigma}, phi={list(phi)}, d=2, P=2"

    def block_gradients(self, noise: torch.Tensor) -> torch.Tensor:
        phi = self.phi.clone().requires_grad_(True)
        dist = torch.distributions.Normal(phi, torch.full_like(phi, self.sigma))
        action, _ = reparameterize_at(dist, noise, batch_ndim=0)
        values = -((action - 1.0) ** 2).sum(-1) + 50.0
        out = []
        for sl in block_slices(noise.shape[0].bit_length() - 1):
            (g,) = torch.autograd.grad(values[sl].sum(), phi, retain_graph=True)
            out.append(g)
        return torch.stack(out)


class FixedPointsSampler(SobolNormalSampler):
    """A :class:`SobolNormalSampler` that returns the points and weights it was given.

    Lets :class:`ATQSACLoss` evaluate its actor term on chosen points (the blocks of one point
    set) without any change to the loss. ``estimator="sac"`` still selects SACLoss's own path.
    """

    def set_points(self, noise: torch.Tensor, weight: torch.Tensor) -> None:
        self._noise, self._weight = noise, weight

    def sample(self, dim=None, *, batch_shape=(), device=None, dtype=None):
        if self.estimator == "sac":
            return super().sample(dim, batch_shape=batch_shape, device=device, dtype=dtype)
        dtype = dtype or torch.get_default_dtype()
        n = self._noise.shape[0]
        self.record_draw(None, n, n)
        return self._noise.to(device=device, dtype=dtype), self._weight.to(device=device, dtype=dtype)


class ActorLossIntegrand:
    """``h(x)``: the gradient of ``ATQSACLoss.actor_loss`` at one shared point, w.r.t. the actor."""

    def __init__(
        self, name: str, loss: ATQSACLoss, states: TensorDict, description: str, dim: int, chunk: int = 1024
    ) -> None:
        if not isinstance(loss.sampler, FixedPointsSampler):
            raise TypeError("the loss needs a FixedPointsSampler")
        self.name, self.loss, self.states, self.description = name, loss, states, description
        self.chunk = int(chunk)
        self.params = [p for p in loss.actor_network_params.values(True, True) if p.requires_grad]
        self.dim = int(dim)
        self.exact = None

    def _grad(self) -> torch.Tensor:
        value, _ = self.loss.actor_loss(self.states)
        grads = torch.autograd.grad(value, self.params)
        return torch.cat([g.reshape(-1) for g in grads]).to(torch.float64)

    def gradient_sum(self, noise: torch.Tensor) -> torch.Tensor:
        """``sum_i grad actor_loss at x_i`` (the loss averages over states), in chunks."""
        self.loss.sampler.estimator = "qmc"  # anything but "sac": the shared-points path
        total = 0.0
        for start in range(0, noise.shape[0], self.chunk):
            pts = noise[start : start + self.chunk]
            self.loss.sampler.set_points(pts, torch.ones(pts.shape[0], dtype=torch.float64))
            total = total + self._grad()
        return total

    def block_gradients(self, noise: torch.Tensor) -> torch.Tensor:
        return torch.stack([self.gradient_sum(noise[sl]) for sl in block_slices(noise.shape[0].bit_length() - 1)])

    def sac_gradient(self) -> torch.Tensor:
        """One SACLoss estimate: an independent sample per state (uses the global RNG)."""
        self.loss.sampler.estimator = "sac"
        try:
            return self._grad()
        finally:
            self.loss.sampler.estimator = "qmc"


# ----------------------------------------------------------------------------- models and data
def random_policy_states(env_id: str, steps: int, seed: int) -> TensorDict:
    """Observations (and actions) of a uniformly random policy on a task (a TorchRL rollout of the
    recipes' env), the same for the same seed: the actions are drawn from ``seed``, not from the global RNG's
    state (left as it was)."""
    from torchrl_atq.recipes.training.envs import make_env

    env = make_env(env_id, seed=seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        data = env.rollout(steps, break_when_any_done=False).select("observation", "action")
    env.close()
    return data


def on_fixed_points(loss: ATQSACLoss) -> ATQSACLoss:
    """``loss`` with a :class:`FixedPointsSampler`, so its actor term is evaluated on given points."""
    loss.sampler = FixedPointsSampler(estimator="qmc", max_level=2, base_level=1)
    return loss


def random_loss(env_id: str, num_cells: int, depth: int, seed: int) -> ATQSACLoss:
    """The recipes' actor, two critics and loss (``recipes.training.models``) at a seeded random initialisation."""
    from torchrl_atq.recipes.training.envs import env_specs, make_env
    from torchrl_atq.recipes.training.models import make_atq_loss, make_sac_models

    env = make_env(env_id)
    specs = env_specs(env)
    env.close()
    torch.manual_seed(seed)
    actor, qvalue = make_sac_models(specs["obs_dim"], specs["action_spec"], num_cells=num_cells, depth=depth)
    return on_fixed_points(make_atq_loss(actor, qvalue, estimator="qmc", num_qvalue_nets=2, seed=seed))


# ----------------------------------------------------------------------------- measurement
def reference(integrand, level: int, sets: int, gen: torch.Generator) -> tuple[torch.Tensor, float]:
    """Mean of ``sets`` estimates on ``2^level`` nested-scrambled points, and its estimated RMSE."""
    if integrand.exact is not None:
        return integrand.exact, 0.0
    estimates = []
    for _ in range(sets):
        noise = draw_point_set("owen", level, integrand.dim, gen)
        estimates.append(integrand.gradient_sum(noise) / noise.shape[0])
    est = torch.stack(estimates)
    ref = est.mean(0)
    # RMSE of the mean of `sets` iid estimates: sqrt(sum_p var_p / sets)
    err = float(est.var(0).sum().div(sets).sqrt()) if sets > 1 else math.nan
    return ref, err


def estimator_table(max_level: int, decays) -> tuple[list, torch.Tensor, torch.Tensor]:
    """Every estimate measured, as block coefficients of a ``2^M``-point set.

    Returns ``(keys, coeffs [K, M+1], xi_prob [K])``: key ``(kind, decay, level)`` with kind
    ``"one"`` (``I_{2^level}``) or ``"two"`` (``G(b=level)`` at one ``xi``, weighted by ``p_xi``).
    The weights come from the library (:func:`estimator_weights`, the same for Sobol' and iid points).
    """
    M = max_level
    keys, rows, probs = [], [], []
    for m in range(M + 1):
        c = block_coefficients(estimator_weights("qmc", M + 1, m))
        rows.append(torch.nn.functional.pad(c, (0, M + 1 - c.numel())))
        keys.append(("one", 0.0, m))
        probs.append(1.0)
    for decay in decays:
        for b in range(M):
            p = level_probabilities(M, b, decay)
            for k in range(1, M - b + 1):
                c = block_coefficients(estimator_weights("atq", M, b, xi=k, level_decay=decay))
                rows.append(torch.nn.functional.pad(c, (0, M + 1 - c.numel())))
                keys.append(("two", decay, b))
                probs.append(float(p[k - 1]))
    return keys, torch.stack(rows), torch.tensor(probs, dtype=torch.float64)


def measure(integrand, max_level: int, replicates: int, families, decays, ref, gen) -> dict:
    """Squared errors per replicate: ``{(estimator, family, decay, level): tensor[replicates]}``.

    For the two-level estimators each replicate's value is ``E_xi |G(b) - ref|^2`` (exact over xi).
    """
    M = max_level
    keys, coeffs, probs = estimator_table(M, decays)
    sq: dict = {}
    for _ in range(replicates):
        for family in families:
            blocks = integrand.block_gradients(draw_point_set(family, M, integrand.dim, gen))
            err = ((coeffs @ blocks - ref) ** 2).sum(1) * probs  # [K]
            acc: dict = {}
            for (kind, decay, level), e in zip(keys, err.tolist(), strict=True):
                if kind == "one":
                    name = ("mc" if family == "iid" else "qmc", family, 0.0, level)
                else:
                    name = ("atq_mc" if family == "iid" else "atq", family, decay, level)
                acc[name] = acc.get(name, 0.0) + e
            for name, e in acc.items():
                sq.setdefault(name, []).append(e)
    if hasattr(integrand, "sac_gradient"):
        for _ in range(replicates):
            g = integrand.sac_gradient()
            sq.setdefault(("sac", "iid", 0.0, 0), []).append(float(((g - ref) ** 2).sum()))
    else:  # toy: one normal draw, i.e. the "mc" estimator at n = 1 (already measured)
        sq[("sac", "iid", 0.0, 0)] = list(sq[("mc", "iid", 0.0, 0)])
    return {k: torch.tensor(v, dtype=torch.float64) for k, v in sq.items()}


def costs(estimator: str, decay: float, level: int, max_level: int) -> tuple[float, float]:
    """Mean drawn and evaluated points per estimate (per state for SAC)."""
    if estimator in ("qmc", "mc"):
        return float(2**level), float(2**level)
    if estimator == "sac":
        return 1.0, 1.0
    return (
        expected_sample_size(max_level, level, decay, estimator),
        expected_evaluated_points(max_level, level, decay, estimator),
    )


def rows_for(part: str, sq: dict, max_level: int) -> list[dict]:
    rows = []
    for (est, family, decay, level), e in sorted(sq.items(), key=lambda kv: (kv[0][0], kv[0][1], kv[0][2], kv[0][3])):
        mse = float(e.mean())
        rmse = math.sqrt(mse)
        se_mse = float(e.std()) / math.sqrt(e.numel()) if e.numel() > 1 else math.nan
        drawn, evaluated = costs(est, decay, level, max_level)
        rows.append(
            {
                "part": part,
                "estimator": est,
                "points": family,
                "level_decay": decay if est.startswith(("atq",)) else "",
                "M": max_level if est.startswith("atq") else "",
                "level": level,
                "mean_drawn": drawn,
                "mean_evaluated": evaluated,
                "rmse": rmse,
                "rmse_se": se_mse / (2 * rmse) if rmse > 0 else math.nan,
                "median_over_mean": float(e.median()) / mse if mse > 0 else math.nan,
                "top1pct_share": top_share(e, 0.01),
                "replicates": e.numel(),
            }
        )
    return rows


def top_share(e: torch.Tensor, frac: float) -> float:
    k = max(1, int(math.ceil(frac * e.numel())))
    total = float(e.sum())
    return float(e.sort(descending=True).values[:k].sum()) / total if total > 0 else math.nan


def fit_slope(levels, rmse) -> float:
    x = torch.tensor(levels, dtype=torch.float64)
    y = torch.log2(torch.tensor(rmse, dtype=torch.float64))
    x = x - x.mean()
    return float((x * (y - y.mean())).sum() / (x * x).sum())


def slopes_for(part: str, sq: dict, max_level: int, groups: int, fit_min: int) -> list[dict]:
    """Slope of log2 RMSE vs log2 n (one-level) or vs b (two-level), pooled and per replicate group."""
    out = []
    keys = sorted({(k[0], k[1], k[2]) for k in sq if k[0] != "sac"})
    for est, family, decay in keys:
        if est in ("qmc", "mc"):
            levels = list(range(fit_min, max_level + 1))
            what = "log2 n"
        else:  # b = M-1 is the 2^M-point rule itself; fit the b where the two levels differ
            levels = list(range(max(1, fit_min - 2), max_level - 1))
            what = "b"
        if len(levels) < 2:
            continue
        errs = torch.stack([sq[(est, family, decay, lv)] for lv in levels])  # [L, R]
        pooled = fit_slope(levels, errs.mean(1).sqrt().tolist())
        group_slopes = [
            fit_slope(levels, chunk.mean(1).sqrt().tolist())
            for chunk in errs.chunk(groups, dim=1)
            if chunk.shape[1] > 0
        ]
        g = torch.tensor(group_slopes, dtype=torch.float64)
        out.append(
            {
                "part": part,
                "estimator": est,
                "points": family,
                "level_decay": decay if est.startswith("atq") else "",
                "fit_over": f"{what} in {levels[0]}..{levels[-1]}",
                "slope": pooled,
                "group_mean": float(g.mean()),
                "group_std": float(g.std()) if g.numel() > 1 else 0.0,
                "group_min": float(g.min()),
                "group_max": float(g.max()),
                "groups": g.numel(),
                "theory": theory_slope(est, family, decay=decay, levels=levels, max_level=max_level),
            }
        )
    return out


def two_level_mc_law(b: int, max_level: int) -> float:
    """The exact MSE of two-level MC with level decay r = 1, per unit of the integrand's variance:
    ``2^-b (M - b - 1.5 + 2^(1-M+b))`` (docs/results/toy_and_estimator_accuracy.md).

    Examples:
        >>> two_level_mc_law(4, 6) * 200  # var(h) = 200 on the toy
        12.5
    """
    return 2.0**-b * (max_level - b - 1.5 + 2.0 ** (1 - max_level + b))


def theory_slope(est: str, family: str, *, decay=None, levels=(), max_level: int | None = None) -> str:
    """What Theorem 1 says of the fitted slope, for slopes.csv's ``theory`` column. Two-level MC's
    ``2^-b/2`` is a bound: at fixed M its RMSE falls faster in b, and with r = 1 the column also gives the
    slope of its exact law fitted over the same ``levels``.

    Examples:
        >>> theory_slope("atq_mc", "iid", decay=1.0, levels=range(1, 8), max_level=9)
        '-0.5 bound (Thm 1, eq. 15/16); exact iid law (r = 1) over b in 1..7: -0.72'
        >>> theory_slope("mc", "iid")
        '-0.5 (Thm 1, eq. 15/16)'
    """
    if est == "mc":
        return "-0.5 (Thm 1, eq. 15/16)"
    if est == "atq_mc":
        line = "-0.5 bound (Thm 1, eq. 15/16)"
        levels = list(levels)
        if decay is not None and float(decay) == 1.0 and max_level is not None and len(levels) >= 2:
            law = [math.sqrt(two_level_mc_law(b, max_level)) for b in levels]
            line += f"; exact iid law (r = 1) over b in {levels[0]}..{levels[-1]}: {fit_slope(levels, law):.2f}"
        return line
    if family == "owen":
        return "-1 (+eps) (Thm 1, eq. 13/14)"
    return "none (Thm 1 assumes nested scrambling)"


def equal_cost(part: str, sq: dict, max_level: int, decays) -> list[dict]:
    """ATQ (Owen) at mean cost C vs plain QMC (Owen, log-log interpolated) and MC at the same C."""
    M = max_level
    qmc = [math.sqrt(float(sq[("qmc", "owen", 0.0, m)].mean())) for m in range(M + 1)]
    # MC: n * MSE(n) estimates the per-point variance at every n; pool them
    var_mc = sum(float(sq[("mc", "iid", 0.0, m)].mean()) * 2**m for m in range(M + 1)) / (M + 1)
    out = []
    for decay in decays:
        for b in range(M):
            drawn, evaluated = costs("atq", decay, b, M)
            rm = math.sqrt(float(sq[("atq", "owen", decay, b)].mean()))
            rm_mc = math.sqrt(float(sq[("atq_mc", "iid", decay, b)].mean()))
            for basis, c in (("evaluated", evaluated), ("drawn", drawn)):
                lc = math.log2(c)
                lo = min(int(math.floor(lc)), M - 1)
                t = lc - lo
                q = 2 ** ((1 - t) * math.log2(qmc[lo]) + t * math.log2(qmc[lo + 1]))
                out.append(
                    {
                        "part": part,
                        "level_decay": decay,
                        "b": b,
                        "cost_basis": basis,
                        "mean_cost": c,
                        "rmse_atq": rm,
                        "rmse_qmc_same_cost": q,
                        "rmse_mc_same_cost": math.sqrt(var_mc / c),
                        "rmse_atq_mc": rm_mc,
                        "atq_over_qmc": rm / q,
                        "atq_over_mc": rm / math.sqrt(var_mc / c),
                    }
                )
    return out


def build_integrand(part: str, args, data_cache: dict, gen_seed: int):
    if part == "toy":
        return ToyIntegrand()
    if "data" not in data_cache:
        data_cache["data"] = random_policy_states(args.env, args.rollout_steps, args.seed)
    data = data_cache["data"]
    g = torch.Generator().manual_seed(args.seed + 17)
    idx = torch.randperm(data.shape[0], generator=g)[: args.states]
    states = data[idx].select("observation")
    act_dim = int(data["action"].shape[-1])
    if part == "random":
        loss = random_loss(args.env, args.num_cells, args.depth, gen_seed)
        desc = (
            f"ATQSACLoss actor gradient at random initialisation ({args.env}, d={act_dim}, "
            f"{args.depth}x{args.num_cells} MLPs, 2 critics, alpha=1, {args.states} random-policy states)"
        )
        return ActorLossIntegrand(part, loss, states, desc, act_dim)
    from torchrl_atq.recipes.trained_models import load_loss

    loss, ckpt = load_loss(args.checkpoint)
    on_fixed_points(loss)
    net = ckpt.setting
    desc = (
        f"ATQSACLoss actor gradient, trained actor/critics ({ckpt.describe()}, alpha "
        f"{float(loss.log_alpha.detach().exp()):.3g}); d={act_dim}, "
        f"{net('network.depth')}x{net('network.num_cells')} MLPs, "
        f"{net('network.num_qvalue_nets')} critics, {args.states} random-policy states"
    )
    return ActorLossIntegrand(part, loss, states, desc, act_dim)
