"""The toy experiment of the ATQ paper (Sec. 5.1, Fig. 1), through the library's estimators
(``sota_scripts/toy.py`` is its command line).

The "soft Q-function" is known, ``Q~(a) = -||a - 1||^2 + 50``, the policy is ``a = phi + sigma X``
with ``X ~ N(0, I_2)`` and ``sigma = 5``, and policy iteration is gradient ascent on
``J(phi) = E_X[Q~(phi + sigma X)]``, whose maximiser is ``phi = (1, 1)``. Every estimator is a
weighted sum ``G = sum_i w_i grad_phi Q~(phi + sigma x_i)``: the points and weights come from
:class:`torchrl_atq.sampler.SobolNormalSampler`, the actions from
:func:`torchrl_atq.loss.reparameterize_at`, the gradient from autograd. The exact gradient is
``-2 (phi - 1)``, so each estimate's error is known exactly.

Outputs (under ``out_dir``): ``toy_paths.png`` (the ascent paths over the contour map of Q~),
``toy_rmse.png`` (the RMSE of the gradient estimates over the iterations), ``toy_summary.csv`` and
``toy_rmse.csv``; and a printed table: points per iteration (drawn and evaluated, measured and
expected), RMSE per estimator, distance to the optimum at the end.

Run::

    python sota_scripts/toy.py                       # defaults of conf/toy/toy.yaml, a few seconds
    python sota_scripts/toy.py steps=200 lr=0.02 seeds=[0,1,2,3,4,5,6,7] out_dir=runs/toy
"""

from __future__ import annotations

import csv
import math
import os
import time
from dataclasses import dataclass, field

import torch

from torchrl_atq.estimators import expected_evaluated_points, expected_sample_size
from torchrl_atq.loss import reparameterize_at
from torchrl_atq.sampler import SobolNormalSampler

OPTIMUM = (1.0, 1.0)


def q_tilde(action: torch.Tensor) -> torch.Tensor:
    """``Q~(a) = -||a - 1||^2 + 50`` over the last dimension."""
    return -((action - 1.0) ** 2).sum(-1) + 50.0


def exact_gradient(phi: torch.Tensor) -> torch.Tensor:
    """``grad_phi E_X[Q~(phi + sigma X)] = -2 (phi - 1)`` (independent of sigma)."""
    return -2.0 * (phi - 1.0)


class IIDNormalSampler:
    """Plain MC with any number of iid normals (equal weights), same interface as the sampler.

    Only for sizes the library's ``"mc"`` estimator cannot express (it uses ``2^b`` points), such
    as the paper's MC-50.
    """

    estimator = "mc"

    def __init__(self, dim: int, num_points: int, generator: torch.Generator) -> None:
        if num_points < 1:
            raise ValueError(f"num_points must be >= 1, got {num_points}.")
        self.dim, self.num_points, self.generator = dim, int(num_points), generator
        self.last_num_points = self.last_num_evaluated = 0
        self.expected_sample_size = float(num_points)

    def sample(self):
        noise = torch.randn(self.num_points, self.dim, generator=self.generator, dtype=torch.float64)
        self.last_num_points = self.last_num_evaluated = self.num_points
        return noise, torch.full((self.num_points,), 1.0 / self.num_points, dtype=torch.float64)


def make_sampler(spec: dict, dim: int, generator: torch.Generator):
    """A :class:`SobolNormalSampler` for one estimator entry of the config (or the iid fallback)."""
    spec = dict(spec)
    estimator = spec.pop("estimator")
    num_points = spec.pop("num_points", None)
    if num_points is not None:
        n = int(num_points)
        if estimator != "mc":
            raise ValueError(f"num_points is only for estimator 'mc', not {estimator!r}.")
        if n & (n - 1):  # not a power of two: the library cannot express it
            return IIDNormalSampler(dim, n, generator)
        spec.setdefault("max_level", n.bit_length())
        spec["base_level"] = n.bit_length() - 1
    spec.setdefault("max_level", 6)
    spec.setdefault("base_level", spec["max_level"] - 1)
    return SobolNormalSampler(dim, estimator=estimator, generator=generator, dtype=torch.float64, **spec)


def expected_counts(sampler) -> tuple[float, float]:
    """Mean drawn and evaluated points per estimate, from the library's formulas."""
    if isinstance(sampler, IIDNormalSampler):
        return float(sampler.num_points), float(sampler.num_points)
    args = (sampler.max_level, sampler.base_level, sampler.level_decay, sampler.estimator)
    return expected_sample_size(*args), expected_evaluated_points(*args)


def estimate_gradient(sampler, phi: torch.Tensor, sigma: float) -> torch.Tensor:
    """One estimate ``sum_i w_i grad_phi Q~(phi + sigma x_i)`` at the sampler's next draw."""
    noise, weight = sampler.sample()
    phi = phi.detach().clone().requires_grad_(True)
    dist = torch.distributions.Normal(phi, torch.full_like(phi, sigma))
    action, _ = reparameterize_at(dist, noise.reshape(-1, phi.numel()), batch_ndim=0)
    (grad,) = torch.autograd.grad((weight * q_tilde(action)).sum(), phi)
    return grad


@dataclass
class EstimatorRun:
    """What one estimator did over all seeds."""

    name: str
    paths: dict = field(default_factory=dict)  # seed -> [steps + 1, 2]
    sq_err: list = field(default_factory=list)  # per seed: [steps, replicates]
    drawn: list = field(default_factory=list)  # every draw's point-set size
    evaluated: list = field(default_factory=list)  # every draw's non-zero-weight points
    expected_drawn: float = math.nan
    expected_evaluated: float = math.nan


def run_estimator(name: str, spec: dict, cfg, index: int) -> EstimatorRun:
    out = EstimatorRun(name)
    phi0 = torch.tensor(list(cfg.phi0), dtype=torch.float64)
    reps = int(cfg.rmse_replicates)
    if reps < 1:
        raise ValueError(f"rmse_replicates must be >= 1, got {reps}.")
    for seed in cfg.seeds:
        gen = torch.Generator().manual_seed(1_000_003 * int(seed) + 7919 * index)
        sampler = make_sampler(spec, phi0.numel(), gen)
        out.expected_drawn, out.expected_evaluated = expected_counts(sampler)
        phi = phi0.clone()
        path, errs = [phi.clone()], []
        for _ in range(int(cfg.steps)):
            truth = exact_gradient(phi)
            row = []
            step = None
            for r in range(reps):
                g = estimate_gradient(sampler, phi, float(cfg.sigma))
                out.drawn.append(sampler.last_num_points)
                out.evaluated.append(sampler.last_num_evaluated)
                row.append(float(((g - truth) ** 2).sum()))
                if r == 0:
                    step = g
            errs.append(row)
            phi = phi + float(cfg.lr) * step
            path.append(phi.clone())
        out.paths[int(seed)] = torch.stack(path)
        out.sq_err.append(torch.tensor(errs, dtype=torch.float64))
    return out


def summarize(run: EstimatorRun) -> dict:
    sq = torch.stack(run.sq_err)  # [seeds, steps, reps]
    final = torch.stack([p[-1] for p in run.paths.values()])
    dist = (final - torch.tensor(OPTIMUM, dtype=torch.float64)).norm(dim=-1)
    return {
        "estimator": run.name,
        "drawn_mean": sum(run.drawn) / len(run.drawn),
        "drawn_expected": run.expected_drawn,
        "evaluated_mean": sum(run.evaluated) / len(run.evaluated),
        "evaluated_expected": run.expected_evaluated,
        "rmse": float(sq.mean().sqrt()),
        "num_estimates": sq.numel(),
        "final_distance_mean": float(dist.mean()),
        "final_distance_std": float(dist.std()) if dist.numel() > 1 else 0.0,
    }


def print_table(rows: list[dict], cfg, seconds: float) -> None:
    print(
        f"Toy (Sec. 5.1): sigma={cfg.sigma}, phi0={list(cfg.phi0)}, steps={cfg.steps}, lr={cfg.lr}, "
        f"seeds={list(cfg.seeds)}, {cfg.rmse_replicates} estimates per iterate ({seconds:.1f} s)"
    )
    head = (
        f"| {'estimator':<26} | drawn/iter (expected) | evaluated/iter (expected) | grad RMSE "
        f"| final distance to (1, 1) |"
    )
    print(head)
    print("|" + "|".join("-" * (len(c)) for c in head.split("|")[1:-1]) + "|")
    for r in rows:
        print(
            f"| {r['estimator']:<26} | {r['drawn_mean']:8.2f} ({r['drawn_expected']:6.2f})    "
            f"| {r['evaluated_mean']:8.2f} ({r['evaluated_expected']:6.2f})        "
            f"| {r['rmse']:9.3f} | {r['final_distance_mean']:8.3f} +- {r['final_distance_std']:.3f}       |"
        )


def write_outputs(runs: list[EstimatorRun], rows: list[dict], cfg) -> None:
    out_dir = str(cfg.out_dir)
    os.makedirs(out_dir, exist_ok=True)
    with open(os.path.join(out_dir, "toy_summary.csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    with open(os.path.join(out_dir, "toy_rmse.csv"), "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["iteration"] + [r.name for r in runs])
        curves = [torch.stack(r.sq_err).mean((0, 2)).sqrt() for r in runs]
        for t in range(int(cfg.steps)):
            writer.writerow([t] + [f"{float(c[t]):.6g}" for c in curves])
    if not cfg.plot:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    seed = int(cfg.plot_seed)
    pts = torch.cat([r.paths[seed] for r in runs if seed in r.paths])
    lo = min(float(pts.min()), -1.0 + min(OPTIMUM)) - 1.0
    hi = max(float(pts.max()), 1.0 + max(OPTIMUM)) + 1.0
    grid = torch.linspace(lo, hi, 200, dtype=torch.float64)
    xx, yy = torch.meshgrid(grid, grid, indexing="xy")
    zz = q_tilde(torch.stack([xx, yy], -1))
    fig, ax = plt.subplots(figsize=(5.5, 5))
    cs = ax.contourf(xx.numpy(), yy.numpy(), zz.numpy(), levels=20, cmap="Greys_r", alpha=0.6)
    fig.colorbar(cs, ax=ax, label="Q~(a)")
    for r in runs:
        p = r.paths[seed].numpy()
        ax.plot(p[:, 0], p[:, 1], ".-", lw=1, ms=2, label=r.name)
    ax.plot(*cfg.phi0, "ks", label="start")
    ax.plot(*OPTIMUM, "r*", ms=12, label="optimum (1, 1)")
    ax.set_xlabel("a_1 (phi_1)")
    ax.set_ylabel("a_2 (phi_2)")
    ax.set_title(f"Gradient ascent paths, lr={cfg.lr}, seed {seed}")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "toy_paths.png"), dpi=80)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    for r, c in zip(runs, curves, strict=True):
        ax.semilogy(range(int(cfg.steps)), c.numpy(), label=r.name)
    ax.set_xlabel("iteration")
    ax.set_ylabel("RMSE of the gradient estimate")
    ax.set_title(f"{len(cfg.seeds)} seeds x {cfg.rmse_replicates} estimates per iterate")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(os.path.join(out_dir, "toy_rmse.png"), dpi=80)
    plt.close(fig)


def run(cfg) -> tuple[list[EstimatorRun], list[dict]]:
    """Run every estimator of ``cfg`` (a DictConfig or anything with the same attributes)."""
    torch.set_num_threads(int(cfg.threads))
    start = time.perf_counter()
    runs = [run_estimator(name, spec, cfg, i) for i, (name, spec) in enumerate(cfg.estimators.items())]
    rows = [summarize(r) for r in runs]
    print_table(rows, cfg, time.perf_counter() - start)
    write_outputs(runs, rows, cfg)
    return runs, rows
