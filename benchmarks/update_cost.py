"""Cost of one full SAC update: TorchRL's SACLoss vs ATQSACLoss with n shared points.

For each n in --points, times a full update (loss forward, backward, Adam step, soft target
update) on a batch of --batch states with 2 critics of 256x256 (HalfCheetah sizes: 17-dim
observations, 6-dim actions). ATQSACLoss runs the plain-QMC kind with n = 2^b points so that n is
fixed (the two-level kinds draw n at random; their cost at a given n is the same), once with
each critic-call path of the actor term (``actor_critic_call="vmap"`` and ``"loop"``). It also
reports the sampler's share of the ATQ step and the achieved GFLOP/s of the critic evaluation on
the [n, N] actor batch against a plain matmul of the same shape measured in the same run.

Goals (issue 2): sampler share <= 5% at n >= 64; ATQ at n = 1 <= 1.1x SACLoss; time growing no
faster than linearly in n.

Usage::

    python benchmarks/update_cost.py --points 1 16 64 256 --repeats 10 --out benchmarks/results

Prints a table and writes ``update_cost.csv`` under --out.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_atq import ATQSACLoss, SobolNormalSampler

OBS, ACT, CELLS = 17, 6, 256


class QNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.mlp = MLP(in_features=OBS + ACT, out_features=1, num_cells=[CELLS, CELLS], activation_class=nn.ReLU)

    def forward(self, obs, act):
        return self.mlp(torch.cat([obs, act], -1))


def make_modules(device):
    spec = Bounded(-torch.ones(ACT), torch.ones(ACT), (ACT,), device=device)
    net = nn.Sequential(MLP(in_features=OBS, out_features=2 * ACT, num_cells=[CELLS, CELLS]), NormalParamExtractor())
    actor = ProbabilisticActor(TensorDictModule(net, ["observation"], ["loc", "scale"]), in_keys=["loc", "scale"],
                               spec=spec, distribution_class=TanhNormal).to(device)
    qvalue = ValueOperator(QNet(), in_keys=["observation", "action"]).to(device)
    return actor, qvalue


def make_batch(n, device):
    return TensorDict(
        {"observation": torch.randn(n, OBS), "action": torch.rand(n, ACT) * 2 - 1,
         ("next", "observation"): torch.randn(n, OBS), ("next", "reward"): torch.randn(n, 1),
         ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
         ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool)}, [n], device=device)


def sync(device):
    if device.type == "cuda":
        torch.cuda.synchronize()


def time_it(fn, repeats, warmup, device):
    for _ in range(warmup):
        fn()
    sync(device)
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync(device)
        out.append(time.perf_counter() - t0)
    return statistics.median(out) * 1e3, min(out) * 1e3


def update_step(loss, optim, updater, batch):
    def step():
        out = loss(batch)
        optim.zero_grad(set_to_none=True)
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        optim.step()
        updater.step()
    return step


def critic_flops(rows):
    # forward of an MLP (OBS+ACT) -> 256 -> 256 -> 1, 2 flops per multiply-add, per critic
    return 2 * rows * ((OBS + ACT) * CELLS + CELLS * CELLS + CELLS)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--points", type=int, nargs="+", default=[1, 16, 64, 256])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--critics", type=int, default=2, help="ensemble size (SAC: 2; SAC-N: 10+)")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--out", default="benchmarks/results")
    args = parser.parse_args(argv)
    for n in args.points:
        if n < 1 or n & (n - 1):
            parser.error(f"--points must be powers of two, got {n}")
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    torch.manual_seed(0)
    batch = make_batch(args.batch, device)
    actor, qvalue = make_modules(device)

    def build(cls, **kw):
        loss = cls(actor, qvalue, num_qvalue_nets=args.critics, **kw)
        loss.make_value_estimator(gamma=0.99)
        optim = torch.optim.Adam(loss.parameters(), lr=3e-4)
        return loss, optim, SoftUpdate(loss, eps=0.995)

    sac, sac_opt, sac_upd = build(SACLoss)
    sac_step = update_step(sac, sac_opt, sac_upd, batch)
    sac_ms, sac_min = time_it(sac_step, args.repeats, args.warmup, device)
    rows = []
    print(f"device={device} threads={args.threads} batch={args.batch} critics={args.critics}x{CELLS}x{CELLS} "
          f"torch={torch.__version__} cpu={platform.processor() or platform.machine()} "
          f"load={os.getloadavg()[0]:.2f}")
    print(f"SACLoss full update: {sac_ms:.2f} ms (median), {sac_min:.2f} ms (min)")
    # SACLoss is re-timed next to every ATQ configuration (paired), so that x_sac compares runs
    # made under the same load on this shared machine
    header = ("n", "path", "update_ms", "update_min_ms", "sac_ms", "x_sac", "ms_per_point", "sampler_ms", "sampler_share",
              "critic_gflops", "matmul_gflops")
    print(" ".join(f"{h:>13}" for h in header))
    for n in args.points:
        b = int(math.log2(n))
        for path in ("vmap", "loop"):
            sampler = SobolNormalSampler(estimator="qmc", max_level=max(b + 1, 1), base_level=b)
            loss, opt, upd = build(ATQSACLoss, sampler=sampler, actor_critic_call=path)
            ms, ms_min = time_it(update_step(loss, opt, upd, batch), args.repeats, args.warmup, device)
            pair_sac, _ = time_it(sac_step, args.repeats, 1, device)
            s_ms, _ = time_it(lambda: sampler.sample(ACT, device=device), max(args.repeats, 20), 2, device)
            # critic evaluation alone on the [n, N] actor batch (both critics, no grad)
            td = batch.select("observation").expand(n, args.batch).clone()
            td["action"] = torch.rand(n, args.batch, ACT, device=device) * 2 - 1
            params = loss._cached_detached_qvalue_params
            call = loss._loop_qnetworkN0 if path == "loop" else loss._vmap_qnetworkN0

            def critic(td=td, params=params, call=call):
                with torch.no_grad():
                    call(td, params)

            c_ms, _ = time_it(critic, args.repeats, 1, device)
            rows_eval = n * args.batch
            gflops = args.critics * critic_flops(rows_eval) / (c_ms * 1e-3) / 1e9
            x = torch.randn(rows_eval, CELLS, device=device)
            w = torch.randn(CELLS, CELLS, device=device)
            m_ms, _ = time_it(lambda: x @ w, args.repeats, 1, device)
            mm_gflops = 2 * rows_eval * CELLS * CELLS / (m_ms * 1e-3) / 1e9
            row = dict(zip(header, (n, path, round(ms, 2), round(ms_min, 2), round(pair_sac, 2),
                                    round(ms / pair_sac, 3), round(ms / n, 3), round(s_ms, 3),
                                    round(s_ms / ms, 4), round(gflops, 2), round(mm_gflops, 2))))
            rows.append(row)
            print(" ".join(f"{v:>13}" for v in row.values()), flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "update_cost.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=header)
        writer.writeheader()
        writer.writerows(rows)
    # the goals, stated as measured (never asserted: this is a benchmark, not a test)
    by = {(r["n"], r["path"]): r for r in rows}
    best = {n: min(by[(n, p)]["update_ms"] for p in ("vmap", "loop")) for n in args.points}
    print("\nGoals:")
    if 1 in best:
        ratio = min(by[(1, p)]["x_sac"] for p in ("vmap", "loop"))
        print(f"  ATQ n=1 / SACLoss (paired) = {ratio:.2f} (goal <= 1.1)")
    for n in args.points:
        if n >= 64:
            share = min(by[(n, p)]["sampler_share"] for p in ("vmap", "loop"))
            print(f"  sampler share at n={n}: {100 * share:.2f}% (goal <= 5%)")
    ns = sorted(best)
    if len(ns) >= 2:
        slope = (math.log(best[ns[-1]]) - math.log(best[ns[0]])) / (math.log(ns[-1]) - math.log(ns[0]))
        print(f"  log-log slope of update time vs n ({ns[0]}..{ns[-1]}): {slope:.2f} (goal <= 1)")
    print(f"wrote {out / 'update_cost.csv'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
