"""Matrix-multiply FLOPs per update of the recipe's SAC, ATQ and QMC updates, counted, not estimated.

Every ``mm`` / ``addmm`` / ``bmm`` / ``baddbmm`` that one :class:`~torchrl_atq.recipes.training.update.SACUpdate`
dispatches (forward, backward, all critics, targets) is counted with its shapes, over ``--updates``
updates on random batches at the CPU-study sizes (HalfCheetah-v5: 17 observations, 6 actions; 64x64
networks, batch 128, 2 critics), and the mean is printed with the mean number of evaluated points.
This is what the FLOP side of the update-cost ratios is: compare it with the measured times of
``benchmarks/loop_cost.py``.

    python benchmarks/update_flops.py                     # SAC, ATQ b=1 of M=5, QMC-32
    python benchmarks/update_flops.py --cells 256 --batch 256 --out benchmarks/results/loop_cost
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torchrl.data import Bounded
from update_cost import ACT, OBS, make_batch  # the cost benchmark's random batches, same sizes

from torchrl_atq.recipes.training.models import make_atq_loss, make_sac_models
from torchrl_atq.recipes.training.update import SACUpdate

#: the estimators counted: name -> make_atq_loss keywords (M=5 as the CPU-study presets)
ARMS = {
    "sac": {"estimator": "sac", "max_level": 5},
    "atq_b1": {"estimator": "atq", "max_level": 5, "base_level": 1},
    "qmc32": {"estimator": "qmc", "max_level": 5, "base_level": 5},
}


class MatmulFlops(TorchDispatchMode):
    """Counts ``2 * m * k * n`` for every matrix multiply dispatched inside the ``with`` block.

    Examples:
        >>> with MatmulFlops() as count:
        ...     _ = torch.ones(4, 3) @ torch.ones(3, 2)
        >>> count.flops
        48
    """

    def __init__(self) -> None:
        super().__init__()
        self.flops = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        op = func._overloadpacket
        aten = torch.ops.aten
        if op in (aten.mm, aten.bmm):
            a, b = args[0].shape, args[1].shape
        elif op in (aten.addmm, aten.baddbmm):
            a, b = args[1].shape, args[2].shape
        else:
            return out
        batch = a[0] if len(a) == 3 else 1
        self.flops += 2 * batch * a[-2] * a[-1] * b[-1]
        return out


def count(arm: str, cells: int, batch: int, critics: int, updates: int) -> dict:
    torch.manual_seed(0)
    spec = Bounded(-torch.ones(ACT), torch.ones(ACT), (ACT,))
    actor, qvalue = make_sac_models(OBS, spec, num_cells=cells)
    loss = make_atq_loss(actor, qvalue, seed=0, num_qvalue_nets=critics, **ARMS[arm])
    update = SACUpdate(loss)
    flops = points = 0
    for _ in range(updates):
        data = make_batch(batch, "cpu")
        with MatmulFlops() as counter:
            update(data)
        flops += counter.flops
        points += loss.sampler.last_num_evaluated
    return {"arm": arm, "mflop_per_update": flops / updates / 1e6, "points_per_update": points / updates}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--arms", nargs="+", default=list(ARMS), choices=list(ARMS))
    parser.add_argument("--cells", type=int, default=64)
    parser.add_argument("--batch", type=int, default=128)
    parser.add_argument("--critics", type=int, default=2)
    parser.add_argument("--updates", type=int, default=200)
    parser.add_argument("--out", default=None, help="folder for update_flops.csv")
    args = parser.parse_args(argv)
    rows = [count(arm, args.cells, args.batch, args.critics, args.updates) for arm in args.arms]
    base = next((r["mflop_per_update"] for r in rows if r["arm"] == "sac"), None)
    print(f"matmul FLOPs per update, {args.cells}x{args.cells}, batch {args.batch}, {args.critics} critics")
    for r in rows:
        r["x_sac"] = r["mflop_per_update"] / base if base else None
        ratio = f", {r['x_sac']:.2f}x SAC" if base else ""
        print(f"  {r['arm']:>7}: {r['mflop_per_update']:.2f} MFLOP, {r['points_per_update']:.2f} points{ratio}")
    if args.out:
        path = Path(args.out) / "update_flops.csv"
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=["arm", "mflop_per_update", "points_per_update", "x_sac"])
            writer.writeheader()
            writer.writerows(rows)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
