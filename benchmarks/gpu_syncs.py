"""Host syncs per update on a GPU: one SAC / ATQ / QMC update of the recipe's models, counted.

On CUDA, ``torch.cuda.set_sync_debug_mode("warn")`` makes torch warn at every synchronizing call
(``.item()``, a blocking copy, ``nonzero``); the warnings of ``--updates`` updates after a warm-up
are counted, each charged to the innermost caller outside torch (the project, TorchRL or
tensordict). On a CPU (``--device cpu``, a dry run of the plumbing) nothing synchronizes, and the
table says so. Prints a table and writes ``syncs.csv`` under ``--out``.

    python benchmarks/gpu_syncs.py --device cuda --out benchmarks/results/gpu/syncs
"""

from __future__ import annotations

import argparse
import collections
import csv
import traceback
import warnings
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_atq.recipes.training.models import make_atq_loss, make_sac_models
from torchrl_atq.recipes.training.update import SACUpdate

PROJECT = str(Path(__file__).resolve().parents[1] / "torchrl_atq")


def batch(n, obs_dim, act_dim, device):
    return TensorDict(
        {
            "observation": torch.randn(n, obs_dim),
            "action": torch.rand(n, act_dim) * 2 - 1,
            ("next", "observation"): torch.randn(n, obs_dim),
            ("next", "reward"): torch.randn(n, 1),
            ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool),
        },
        [n],
    ).to(device)


def caller(stack) -> str:
    for frame in reversed(stack):
        name = frame.filename
        if "/torch/" in name or name == __file__ or "/warnings.py" in name:
            continue
        where = "project" if name.startswith(PROJECT) else "torchrl/tensordict"
        return f"{where}|{Path(name).name}:{frame.lineno}"
    return "torch|?"


def count(estimator, args, device):
    spec = Bounded(-torch.ones(args.act_dim), torch.ones(args.act_dim), (args.act_dim,))
    actor, qvalue = make_sac_models(args.obs_dim, spec, num_cells=args.cells, device=device)
    loss = make_atq_loss(actor, qvalue, estimator=estimator, max_level=args.max_level, base_level=1, seed=0)
    update = SACUpdate(loss, lr=3e-4)
    data = [batch(args.batch, args.obs_dim, args.act_dim, device) for _ in range(4)]
    for i in range(10):  # the optimizer's state and the point-set caches filled
        update(data[i % 4])
    events = collections.Counter()
    if device.type == "cuda":
        torch.cuda.synchronize()
        original = warnings.showwarning

        def record(message, category, filename, lineno, file=None, line=None):
            if "synchroniz" in str(message):
                events[caller(traceback.extract_stack()[:-1])] += 1
            else:
                original(message, category, filename, lineno, file, line)

        warnings.showwarning = record
        torch.cuda.set_sync_debug_mode("warn")
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("always")
                warnings.showwarning = record
                for i in range(args.updates):
                    update(data[i % 4])
        finally:
            torch.cuda.set_sync_debug_mode("default")
            warnings.showwarning = original
    else:
        for i in range(args.updates):
            update(data[i % 4])
    return events


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--estimators", nargs="+", default=["sac", "qmc", "atq"])
    parser.add_argument("--updates", type=int, default=20)
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--obs-dim", type=int, default=17)
    parser.add_argument("--act-dim", type=int, default=6)
    parser.add_argument("--cells", type=int, default=256)
    parser.add_argument("--max-level", type=int, default=5)
    parser.add_argument("--out", default="benchmarks/results/gpu/syncs")
    args = parser.parse_args()
    device = torch.device(args.device)
    rows = []
    for estimator in args.estimators:
        events = count(estimator, args, device)
        per_update = collections.Counter()
        for key, n in events.items():
            per_update[key.split("|")[0]] += n / args.updates
        rows.append(
            {
                "device": str(device),
                "estimator": estimator,
                "syncs_per_update_project": round(per_update["project"], 2),
                "syncs_per_update_torchrl": round(per_update["torchrl/tensordict"], 2),
                "syncs_per_update_torch": round(per_update["torch"], 2),
                "callers": "; ".join(f"{k} x{v / args.updates:g}" for k, v in sorted(events.items())),
            }
        )
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "syncs.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print("| device | estimator | project | TorchRL / tensordict | torch | callers |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['device']} | {r['estimator']} | {r['syncs_per_update_project']} | "
            f"{r['syncs_per_update_torchrl']} | {r['syncs_per_update_torch']} | {r['callers'] or '-'} |"
        )
    if device.type != "cuda":
        print("(no CUDA device: nothing synchronizes on a CPU, so every count is 0; this checked the plumbing)")
    print(f"wrote {out / 'syncs.csv'}")


if __name__ == "__main__":
    main()
