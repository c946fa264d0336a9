"""Cost per update of the loops' finite check (:class:`torchrl_atq.recipes.run.finite.FiniteCheck`).

The online and offline loops check every update's loss terms (and gradient norms, where clipping
computes them) for NaN / inf. On the CPU each update is checked at once (``every=1``: a few small
reductions and one read of their result); on another device a flag is kept on the device and read
every :data:`~torchrl_atq.recipes.run.finite.DEVICE_CHECK_EVERY` updates (``every=100``), so that the
check adds no host sync per update. This measures, per configuration:

* ``check_us``: the check alone, called on one update's output (median over calls);
* ``update_ms``: one full SAC update (:class:`~torchrl_atq.recipes.training.update.SACUpdate`, gradient
  clipping on, so the two norms are checked too) and ``with_check_ms``: the update followed by the
  check, timed in interleaved rounds (medians), and the check's share of the update.

HalfCheetah sizes (17-dim observations, 6-dim actions), batch --batch, actor and critics --cells wide.
On a machine with CUDA the same runs on the GPU too (device time, ``torch.cuda.synchronize`` around
each timed block), with the every-update variant (``every=1``, a host sync per update) beside the flag.

Usage::

    python benchmarks/finite_check_cost.py --cells 64 256 --rounds 5 --out benchmarks/results/finite_check

Prints a table and writes ``finite_check_cost.csv`` under --out. Numbers are printed as measured.
"""

from __future__ import annotations

import argparse
import csv
import platform
import statistics
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_atq.recipes.run.finite import FiniteCheck
from torchrl_atq.recipes.training.models import make_atq_loss, make_sac_models
from torchrl_atq.recipes.training.update import SACUpdate

OBS, ACT = 17, 6


def _batch(n: int, device) -> TensorDict:
    return TensorDict(
        {
            "observation": torch.randn(n, OBS),
            "action": torch.rand(n, ACT) * 2 - 1,
            ("next", "observation"): torch.randn(n, OBS),
            ("next", "reward"): torch.randn(n, 1),
            ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        },
        [n],
    ).to(device)


def _sync(device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time(fn, device, repeat: int) -> float:
    """Seconds per call of ``fn``, over ``repeat`` calls."""
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    _sync(device)
    return (time.perf_counter() - t0) / repeat


def measure(cells: int, batch: int, device: torch.device, rounds: int, updates: int, every: int) -> dict:
    spec = Bounded(-torch.ones(ACT), torch.ones(ACT), (ACT,))
    actor, qvalue = make_sac_models(OBS, spec, num_cells=cells, device=device)
    loss = make_atq_loss(actor, qvalue, estimator="sac", max_level=3, seed=0)
    update = SACUpdate(loss, lr=1e-4, max_grad_norm=10.0)
    data = _batch(batch, device)
    out = update(data)  # warm up; also the output the check alone is timed on
    check_alone = FiniteCheck(device, every=every)
    calls = 2000
    check_us = statistics.median(_time(lambda: check_alone(out), device, calls) for _ in range(rounds)) * 1e6
    check = FiniteCheck(device, every=every)

    def plain():
        update(data)

    def checked():
        check(update(data))

    plain_s, checked_s = [], []
    for _ in range(rounds):  # interleaved: both under the same load
        plain_s.append(_time(plain, device, updates))
        checked_s.append(_time(checked, device, updates))
    update_ms, with_check_ms = statistics.median(plain_s) * 1e3, statistics.median(checked_s) * 1e3
    return {
        "device": str(device),
        "cells": cells,
        "batch": batch,
        "every": every,
        "check_us": round(check_us, 2),
        "update_ms": round(update_ms, 4),
        "with_check_ms": round(with_check_ms, 4),
        "check_share_pct": round(100 * check_us / 1e3 / update_ms, 3),
        "threads": torch.get_num_threads(),
        "torch": torch.__version__,
        "machine": platform.processor() or platform.machine(),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, nargs="+", default=[64, 256], help="actor / critic width (default 64 256)")
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds (medians)")
    parser.add_argument("--updates", type=int, default=50, help="updates per timed block")
    parser.add_argument("--out", default="benchmarks/results/finite_check", help="directory of the CSV")
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    configs = [(torch.device("cpu"), 1), (torch.device("cpu"), 100)]
    if torch.cuda.is_available():
        configs += [(torch.device("cuda"), 1), (torch.device("cuda"), 100)]
    rows = [measure(c, args.batch, dev, args.rounds, args.updates, every) for dev, every in configs for c in args.cells]
    print(f"{'device':>6} {'cells':>5} {'every':>5} {'check us':>9} ", end="")
    print(f"{'update ms':>10} {'+check ms':>10} {'share %':>8}")
    for r in rows:
        print(
            f"{r['device']:>6} {r['cells']:>5} {r['every']:>5} {r['check_us']:>9.1f} {r['update_ms']:>10.3f} "
            f"{r['with_check_ms']:>10.3f} {r['check_share_pct']:>8.2f}"
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "finite_check_cost.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {out / 'finite_check_cost.csv'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
