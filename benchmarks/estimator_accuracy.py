"""Accuracy of the policy-gradient estimators: RMSE against a reference, as n (or b) grows.

Three integrands ``h(x)`` (the gradient of an actor objective at one normal point ``x``):

``toy``
    The toy of Sec. 5.1: ``h(x) = grad_phi Q~(phi + sigma x)``, ``Q~(a) = -||a - 1||^2 + 50``,
    ``sigma = 5``, ``d = 2``, at ``phi = (-4, 6)``. The exact gradient ``-2 (phi - 1)`` is the reference.
``random``
    :class:`torchrl_atq.loss.ATQSACLoss`'s actor loss, differentiated w.r.t. the actor parameters,
    for a TanhNormal actor and two critics at random initialisation (``recipes.training.models`` MLPs),
    averaged over ``--states`` states of a MuJoCo task (``--env``, Hopper-v5 by default: ``d = 3``)
    collected by a uniformly random policy.
``trained``
    The same for a trained actor and critics: those of a checkpoint of the online (or offline)
    recipe, ``--checkpoint <run dir>`` (rebuilt by :func:`torchrl_atq.recipes.trained_models.load_loss`;
    the task is the checkpoint's), e.g. of
    ``python sota_scripts/atq_sac_online.py experiment=quickstart estimator=sac``. Measured only
    with ``--checkpoint``; the printed header and the CSV name the checkpoint.

For the network integrands the reference is the mean of ``--ref-sets`` independent estimates on
``2^--ref-level`` nested-scrambled Sobol' points; the script prints the reference's own estimated
RMSE so it can be compared with the smallest RMSE measured.

How an estimate is computed. Every estimator of :mod:`torchrl_atq.estimators` is a weighted sum
``sum_i w_i h(x_i)`` over the first ``n`` points of one point set, and every weight vector the
library produces is constant on the dyadic blocks ``{0}, [1, 2), [2, 4), ..., [2^(k-1), 2^k)``
(this is checked for each one). So one point set of ``2^M`` points per replicate, drawn by
:class:`~torchrl_atq.sampler.SobolNormalSampler`, and the block sums ``B_j = sum_{i in block j}
h(x_i)`` give every estimator exactly: ``I_{2^m}`` (plain QMC / MC) for every ``m <= M`` and
``G(b)`` of eq. 9 for every ``b``, ``xi`` and level decay ``r``. The block sums of the network
integrands are the actual ``ATQSACLoss.actor_loss`` gradients, with the sampler made to return the
block's points (weight 1 each). For ``G(b)`` the mean squared error is averaged over ``xi`` exactly
with the library's :func:`~torchrl_atq.estimators.level_probabilities`
(``E_xi |G - ref|^2 = sum_k p_k |G_{b,k} - ref|^2``), which is the same MSE as drawing ``xi``,
with less noise. SAC's single sample per state is measured with ``estimator="sac"`` on the same
loss (same critics). Point sets of different replicates and scrambles are independent; the
estimates at different ``n`` within one replicate share points (as prefixes do in ATQ itself).

Printed: the RMSE tables, the fitted log2-log2 slopes (pooled, and their spread over groups of
replicates), ATQ vs plain QMC vs MC at equal mean cost, the error-tail statistics of nested vs
linear scrambles. Written under ``--out``: ``accuracy_<part>.csv``, ``slopes.csv``,
``equal_cost.csv`` and ``accuracy_<part>.png``.

Run (the full study, ~5-10 min on one thread of a shared 2-core CPU)::

    python sota_scripts/atq_sac_online.py experiment=quickstart estimator=sac hydra.run.dir=outputs/online_quick
    python benchmarks/estimator_accuracy.py --checkpoint outputs/online_quick --out outputs/estimator_accuracy
    python benchmarks/estimator_accuracy.py --parts toy --toy-replicates 2048 --out outputs/acc
"""

from __future__ import annotations

import argparse
import csv
import os
import time

import torch

from torchrl_atq.analysis.accuracy import (
    PARTS,
    SOBOL_FAMILIES,
    build_integrand,
    draw_point_set,
    equal_cost,
    measure,
    reference,
    rows_for,
    slopes_for,
)


# ----------------------------------------------------------------------------- output
def write_csv(path: str, rows: list[dict]) -> None:
    if not rows:
        return
    fields = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in r.items()})


def print_tables(part, desc, rows, slopes, eq, max_level, ref_err, seconds) -> None:
    M = max_level
    print(f"\n=== {part}: {desc}")
    print(f"reference RMSE (estimated): {ref_err:.3g}   ({seconds:.0f} s)")
    by = {
        (r["estimator"], r["points"], r["level_decay"] if r["level_decay"] != "" else 0.0, r["level"]): r for r in rows
    }
    print("\nOne-level rules, RMSE vs n (n = 2^m points shared by the batch):")
    print("| estimator | " + " | ".join(f"n={2**m}" for m in range(M + 1)) + " |")
    print("|---" * (M + 2) + "|")
    for est, fam in [("qmc", f) for f in SOBOL_FAMILIES] + [("mc", "iid")]:
        if (est, fam, 0.0, 0) in by:
            print(
                f"| {est}-{fam} | " + " | ".join(f"{by[(est, fam, 0.0, m)]['rmse']:.3g}" for m in range(M + 1)) + " |"
            )
    sac = by.get(("sac", "iid", 0.0, 0))
    if sac:
        print(f"| sac (1 independent sample per state) | {sac['rmse']:.3g} |")
    print(f"\nTwo-level rules G(b), M={M}, RMSE vs b (E over xi exact); mean drawn / evaluated points below:")
    print("| estimator | r | " + " | ".join(f"b={b}" for b in range(M)) + " |")
    print("|---" * (M + 2) + "|")
    decays = sorted({k[2] for k in by if k[0] == "atq"})
    for decay in decays:
        for est, fam in [("atq", f) for f in SOBOL_FAMILIES] + [("atq_mc", "iid")]:
            if (est, fam, decay, 0) in by:
                print(
                    f"| {est}-{fam} | {decay:g} | "
                    + " | ".join(f"{by[(est, fam, decay, b)]['rmse']:.3g}" for b in range(M))
                    + " |"
                )
        print(
            f"| mean drawn | {decay:g} | "
            + " | ".join(f"{by[('atq', 'owen', decay, b)]['mean_drawn']:.4g}" for b in range(M))
            + " |"
        )
        print(
            f"| mean evaluated | {decay:g} | "
            + " | ".join(f"{by[('atq', 'owen', decay, b)]['mean_evaluated']:.4g}" for b in range(M))
            + " |"
        )
    print("\nFitted slopes of log2 RMSE (pooled; spread = mean +- sd [min, max] over replicate groups):")
    print("| estimator | points | r | fit over | slope | groups: mean +- sd [min, max] | Theorem 1 |")
    print("|---|---|---|---|---|---|---|")
    for s in slopes:
        r = "" if s["level_decay"] == "" else f"{s['level_decay']:g}"
        print(
            f"| {s['estimator']} | {s['points']} | {r} | {s['fit_over']} | {s['slope']:.2f} | "
            f"{s['group_mean']:.2f} +- {s['group_std']:.2f} [{s['group_min']:.2f}, {s['group_max']:.2f}] "
            f"({s['groups']} groups) | {s['theory']} |"
        )
    print(
        "\nEqual mean cost (cost = mean evaluated points per estimate; QMC-Owen log-log interpolated, "
        "MC = sqrt(var/cost)):"
    )
    print("| r | b | cost | ATQ | QMC same cost | MC same cost | two-level MC | ATQ/QMC | ATQ/MC |")
    print("|---|---|---|---|---|---|---|---|---|")
    for e in eq:
        if e["cost_basis"] == "evaluated":
            print(
                f"| {e['level_decay']:g} | {e['b']} | {e['mean_cost']:.4g} | {e['rmse_atq']:.3g} | "
                f"{e['rmse_qmc_same_cost']:.3g} | {e['rmse_mc_same_cost']:.3g} | {e['rmse_atq_mc']:.3g} | "
                f"{e['atq_over_qmc']:.2f} | {e['atq_over_mc']:.3f} |"
            )
    print("\nError tails (share of the total squared error in the worst 1% of replicates; median/mean):")
    measured = [f for f in SOBOL_FAMILIES if ("qmc", f, 0.0, 0) in by]  # --scrambles may leave some out
    print("| estimator | n or b | " + " | ".join(measured) + " | iid |")
    print("|---|---|" + "---|" * (len(measured) + 1))
    for lv in sorted({max(1, M // 2), M - 2, M}):
        cells = [by[("qmc", f, 0.0, lv)] for f in measured] + [by[("mc", "iid", 0.0, lv)]]
        print(
            f"| plain, n={2**lv} | | "
            + " | ".join(f"{c['top1pct_share']:.2f}; {c['median_over_mean']:.2f}" for c in cells)
            + " |"
        )


def plot_part(path: str, part: str, desc: str, rows: list[dict], max_level: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4.4))

    def series(est, fam, decay=None):
        sel = [
            r
            for r in rows
            if r["estimator"] == est and r["points"] == fam and (decay is None or r["level_decay"] == decay)
        ]
        return sorted(sel, key=lambda r: r["level"])

    for est, fam, style in [("qmc", "owen", "o-"), ("qmc", "lms", "s--"), ("qmc", "shift", "^:"), ("mc", "iid", "x-")]:
        s = series(est, fam)
        ax1.loglog(
            [r["mean_evaluated"] for r in s], [r["rmse"] for r in s], style, base=2, ms=3, label=f"{est} ({fam})"
        )
    for decay, style in [(1.0, "D-"), (1.5, "v-")]:
        s = series("atq", "owen", decay)
        if s:
            ax1.loglog(
                [r["mean_evaluated"] for r in s],
                [r["rmse"] for r in s],
                style,
                base=2,
                ms=3,
                label=f"ATQ owen r={decay:g} (at mean evaluated cost)",
            )
    sac = [r for r in rows if r["estimator"] == "sac"]
    if sac:
        ax1.plot([1], [sac[0]["rmse"]], "k*", ms=8, label="SAC (1 sample/state)")
    ax1.set_xlabel("points per estimate (mean evaluated)")
    ax1.set_ylabel("RMSE of the actor gradient")
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=6)
    ax1.set_title(f"{part}: RMSE vs cost", fontsize=9)
    for est, fam, decay, style in [
        ("atq", "owen", 1.0, "D-"),
        ("atq", "owen", 1.5, "v-"),
        ("atq", "lms", 1.0, "s--"),
        ("atq_mc", "iid", 1.0, "x-"),
    ]:
        s = series(est, fam, decay)
        if s:
            ax2.semilogy(
                [r["level"] for r in s], [r["rmse"] for r in s], style, base=2, ms=3, label=f"{est} ({fam}) r={decay:g}"
            )
    s = series("atq", "owen", 1.0)
    if s:
        y0, b0 = s[1]["rmse"], s[1]["level"]
        bs = [r["level"] for r in s]
        ax2.semilogy(bs, [y0 * 2.0 ** (-(b - b0)) for b in bs], "k:", lw=0.8, base=2, label="slope -1")
        ax2.semilogy(bs, [y0 * 2.0 ** (-(b - b0) / 2) for b in bs], "k-.", lw=0.8, base=2, label="slope -1/2")
    ax2.set_xlabel(f"base level b (M={max_level})")
    ax2.grid(True, which="both", alpha=0.3)
    ax2.legend(fontsize=6)
    ax2.set_title("two-level G(b): RMSE vs b", fontsize=9)
    import textwrap

    fig.suptitle("\n".join(textwrap.wrap(desc, 140)), fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=72)
    plt.close(fig)


# ----------------------------------------------------------------------------- main
def parse_args(argv=None):
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--out", default="outputs/estimator_accuracy", help="directory for CSVs and PNGs")
    p.add_argument(
        "--parts",
        default=None,
        help=f"comma list of {PARTS}; default toy,random, and trained when --checkpoint is given",
    )
    p.add_argument("--max-level", type=int, default=10, help="M: point sets of 2^M; ATQ's max level")
    p.add_argument("--replicates", type=int, default=64, help="independent point sets (network parts)")
    p.add_argument("--toy-replicates", type=int, default=1024, help="independent point sets (toy)")
    p.add_argument("--groups", type=int, default=8, help="replicate groups for the spread of the slopes")
    p.add_argument("--fit-min", type=int, default=3, help="smallest log2 n in the slope fits")
    p.add_argument("--level-decays", default="1,1.5", help="ATQ level-law ratio exponents r")
    p.add_argument("--scrambles", default="owen,lms,shift", help="Sobol' randomizations measured")
    p.add_argument("--ref-level", type=int, default=14, help="reference: 2^ref-level nested-scrambled points")
    p.add_argument("--ref-sets", type=int, default=2, help="independent reference sets averaged")
    p.add_argument("--env", default=None, help="task of the states (default: the checkpoint's, else Hopper-v5)")
    p.add_argument("--states", type=int, default=32, help="states averaged in h (eq. 6)")
    p.add_argument("--num-cells", type=int, default=64)
    p.add_argument("--depth", type=int, default=2)
    p.add_argument("--rollout-steps", type=int, default=5000, help="random-policy transitions collected")
    p.add_argument(
        "--checkpoint",
        default=None,
        help="trained actor/critics: a run (or checkpoint) of sota_scripts/atq_sac_online.py / atq_sac_offline.py",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--no-plot", action="store_true")
    args = p.parse_args(argv)
    default_parts = "toy,random" + (",trained" if args.checkpoint else "")
    args.parts = [s for s in (args.parts or default_parts).split(",") if s]
    for part in args.parts:
        if part not in PARTS:
            p.error(f"unknown part {part!r}; accepted: {', '.join(PARTS)}")
    if "trained" in args.parts and not args.checkpoint:
        p.error(
            "the 'trained' part needs --checkpoint: a run of the online recipe, e.g. "
            "python sota_scripts/atq_sac_online.py experiment=quickstart estimator=sac "
            "hydra.run.dir=outputs/online_quick, then --checkpoint outputs/online_quick"
        )
    if args.checkpoint:
        from torchrl_atq.recipes.trained_models import read_recipe_checkpoint

        env = read_recipe_checkpoint(args.checkpoint).env_id
        if args.env not in (None, env):  # the states must come from the checkpoint's task
            p.error(f"--env {args.env}: the checkpoint {args.checkpoint} is for {env}")
        args.env = env
    args.env = args.env or "Hopper-v5"
    args.level_decays = [float(s) for s in args.level_decays.split(",") if s]
    args.scrambles = [s for s in args.scrambles.split(",") if s]
    if "owen" not in args.scrambles:
        p.error("--scrambles must include 'owen' (the reference and the equal-cost table use it)")
    if 1.0 not in args.level_decays:
        p.error("--level-decays must include 1 (the paper's law)")
    if args.max_level < 3:
        p.error("--max-level must be >= 3")
    return args


def main(argv=None) -> dict:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    os.makedirs(args.out, exist_ok=True)
    families = list(args.scrambles) + ["iid"]
    all_rows, all_slopes, all_eq, data_cache = [], [], [], {}
    print(
        f"estimator accuracy: M={args.max_level}, scrambles={args.scrambles}, level decays={args.level_decays}, "
        f"reference 2^{args.ref_level} x {args.ref_sets} (Owen), torch {torch.__version__}, "
        f"{torch.get_num_threads()} thread(s)"
    )
    for i, part in enumerate(args.parts):
        t0 = time.perf_counter()
        gen = torch.Generator().manual_seed(args.seed * 1000 + i)
        torch.manual_seed(args.seed * 1000 + i)
        integrand = build_integrand(part, args, data_cache, args.seed * 1000 + i)
        reps = args.toy_replicates if part == "toy" else args.replicates
        ref, ref_err = reference(integrand, args.ref_level, args.ref_sets, gen)
        if part == "toy":  # the exact reference; check a nested-scrambled 2^ref-level estimate against it
            est = integrand.block_gradients(draw_point_set("owen", args.ref_level, 2, gen)).sum(0) / 2**args.ref_level
            ref_err = float((est - ref).norm())
        sq = measure(integrand, args.max_level, reps, families, args.level_decays, ref, gen)
        rows = rows_for(part, sq, args.max_level)
        slopes = slopes_for(part, sq, args.max_level, min(args.groups, reps), args.fit_min)
        eq = equal_cost(part, sq, args.max_level, args.level_decays)
        seconds = time.perf_counter() - t0
        print_tables(part, integrand.description, rows, slopes, eq, args.max_level, ref_err, seconds)
        for r in rows:
            r["reference_rmse"] = ref_err
            r["integrand"] = integrand.description
        write_csv(os.path.join(args.out, f"accuracy_{part}.csv"), rows)
        if not args.no_plot:
            plot_part(os.path.join(args.out, f"accuracy_{part}.png"), part, integrand.description, rows, args.max_level)
        all_rows += rows
        all_slopes += slopes
        all_eq += eq
    write_csv(os.path.join(args.out, "slopes.csv"), all_slopes)
    write_csv(os.path.join(args.out, "equal_cost.csv"), all_eq)
    return {"rows": all_rows, "slopes": all_slopes, "equal_cost": all_eq}


if __name__ == "__main__":
    main()
