"""How much error bf16 / fp16 critic evaluations add to the actor gradient, against the estimator's own.

For a SAC actor and its critics (at random initialisation, and trained: a recipe checkpoint), and for
n = 2^4 ... 2^10 nested-scrambled Sobol' points, each replicate draws one point set and computes the
actor gradient of ``ATQSACLoss`` (the plain-QMC estimate on those n points, averaged over the
states) three ways: with exact critic evaluations (``actor_critic_dtype=None``) and under bf16 and
fp16 autocast. Reported per n:

* ``rmse_qmc``: the estimator's own error, RMS over replicates of ``||g_fp32 - g_ref||`` with
  ``g_ref`` a 2^--ref-level point reference (the integrands, states and reference are those of
  ``benchmarks/estimator_accuracy.py``);
* ``rms_<dtype>``: RMS of ``||g_<dtype> - g_fp32||`` at the same points (what the precision adds);
* ``ratio_<dtype>`` = rms / rmse_qmc. The criterion used here: a precision is
  affordable up to the largest n where the ratio stays below 0.25. Plain QMC at n points is the
  most accurate estimator at that n, so the criterion is conservative for ATQ (whose error at the
  same number of points is larger).

Usage::

    python sota_scripts/atq_sac_online.py env=hopper estimator=sac collector.total_frames=12000 \\
        collector.init_random_frames=2000 hydra.run.dir=outputs/hopper_sac_12k
    python benchmarks/precision_accuracy.py --checkpoint outputs/hopper_sac_12k --out benchmarks/results/precision

Prints a table and writes ``precision_accuracy.csv`` under --out.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import time
from pathlib import Path

import torch

from torchrl_atq.analysis.accuracy import build_integrand, draw_point_set, reference

DTYPES = {"bfloat16": torch.bfloat16, "float16": torch.float16}


def measure(integrand, levels, replicates, dtypes, ref, gen) -> list[dict]:
    loss = integrand.loss
    rows = []
    for level in levels:
        n = 2**level
        sq_est, sq_prec = [], {d: [] for d in dtypes}
        for _ in range(replicates):
            noise = draw_point_set("owen", level, integrand.dim, gen)
            loss.actor_critic_dtype = None
            g32 = integrand.gradient_sum(noise) / n
            sq_est.append(float((g32 - ref).pow(2).sum()))
            for d in dtypes:
                loss.actor_critic_dtype = DTYPES[d]
                g = integrand.gradient_sum(noise) / n
                sq_prec[d].append(float((g - g32).pow(2).sum()))
            loss.actor_critic_dtype = None
        row = {
            "part": integrand.name,
            "n": n,
            "replicates": replicates,
            "rmse_qmc": math.sqrt(sum(sq_est) / replicates),
            "grad_norm": float(ref.norm()),
        }
        for d in dtypes:
            rms = math.sqrt(sum(sq_prec[d]) / replicates)
            row[f"rms_{d}"] = rms
            row[f"ratio_{d}"] = rms / row["rmse_qmc"]
        rows.append(row)
        print(
            "  " + "  ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()), flush=True
        )
    return rows


def affordable_up_to(rows, part, dtype, limit=0.25):
    """Largest n (from the smallest up, without a gap) whose ratio stays below ``limit``."""
    best = None
    for row in sorted((r for r in rows if r["part"] == part), key=lambda r: r["n"]):
        if row[f"ratio_{dtype}"] >= limit:
            break
        best = row["n"]
    return best


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--parts", default=None, help="random,trained (default: random, and trained with --checkpoint)")
    p.add_argument("--checkpoint", default=None, help="run dir of an online/offline recipe run (trained part)")
    p.add_argument("--levels", default="4,5,6,7,8,9,10", help="log2 n")
    p.add_argument("--replicates", type=int, default=16)
    p.add_argument("--dtypes", default="bfloat16,float16")
    p.add_argument("--ref-level", type=int, default=13)
    p.add_argument("--ref-sets", type=int, default=2)
    p.add_argument("--env", default=None, help="task of the random part (default: the checkpoint's, else Hopper-v5)")
    p.add_argument("--states", type=int, default=32)
    p.add_argument("--num-cells", type=int, default=256, help="random part: the recipes' default 256x256")
    p.add_argument("--depth", type=int, default=2)
    p.add_argument("--rollout-steps", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default="benchmarks/results/precision")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    parts = args.parts.split(",") if args.parts else ["random"] + (["trained"] if args.checkpoint else [])
    if "trained" in parts and not args.checkpoint:
        p.error("the trained part needs --checkpoint <run dir>")
    if args.env is None:
        if args.checkpoint:
            from torchrl_atq.recipes.trained_models import load_loss

            args.env = load_loss(args.checkpoint)[1].setting("env.name")
        else:
            args.env = "Hopper-v5"
    levels = [int(x) for x in args.levels.split(",")]
    dtypes = [d for d in args.dtypes.split(",") if d]
    for d in dtypes:
        if d not in DTYPES:
            p.error(f"--dtypes: {d!r} is not one of {', '.join(DTYPES)}")
    print(f"torch={torch.__version__} threads={args.threads} load={os.getloadavg()[0]:.2f} env={args.env}")
    rows, cache = [], {}
    for part in parts:
        t0 = time.perf_counter()
        integrand = build_integrand(part, args, cache, gen_seed=args.seed)
        gen = torch.Generator().manual_seed(args.seed + 1)
        ref, ref_err = reference(integrand, args.ref_level, args.ref_sets, gen)
        print(
            f"[{part}] {integrand.description}\n  reference: 2^{args.ref_level} points x {args.ref_sets}, "
            f"estimated RMSE {ref_err:.3g}, |g_ref| = {float(ref.norm()):.4g}",
            flush=True,
        )
        rows += measure(integrand, levels, args.replicates, dtypes, ref, gen)
        print(f"  ({time.perf_counter() - t0:.0f} s)")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "precision_accuracy.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {out / 'precision_accuracy.csv'}")
    for part in parts:
        for d in dtypes:
            print(
                f"{part}: {d} stays below 25% of the QMC estimator's own RMSE up to n = "
                f"{affordable_up_to(rows, part, d)}"
            )
    return rows


if __name__ == "__main__":
    main()
