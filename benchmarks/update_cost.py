"""Cost of one full SAC update: plain PyTorch, TorchRL's SACLoss, and the recipes' update step
(:class:`torchrl_atq.recipes.training.update.SACUpdate`) with SAC and with ATQSACLoss at n shared points,
in fp32 and bf16 (``actor_critic_dtype``), for 2 and 10 critics, plus the matmul ceiling.

A full update = loss forward + backward + Adam step + soft target update, batch --batch states,
HalfCheetah sizes (17-dim observations, 6-dim actions), actor and critics 256x256. ATQSACLoss runs the
plain-QMC kind with n = 2^b points (n fixed; the two-level kinds cost the same at the same n).
Every configuration is built first and then timed in interleaved rounds (one update of each per
round), so that the ratios compare updates made under the same load on a shared machine; the table
gives medians over rounds and the ratio to the SACLoss update of the same round.

Usage::

    python benchmarks/update_cost.py --critics 2 10 --points 1 16 64 256 1024 --rounds 7 --out benchmarks/results
    python benchmarks/update_cost.py --chunk-sweep 1024 2048 4096 8192 16384 0 --points 64 256 1024
    python benchmarks/update_cost.py --memory --points 1024            # peak RSS added by the actor term
    python benchmarks/update_cost.py --compile --points 16             # torch.compile: compile time and speedup

Prints tables and writes ``update_cost.csv`` (and ``chunk_sweep.csv``, ``memory.csv``,
``compile.csv``) under --out. Goals are printed as measured, never asserted.
"""

from __future__ import annotations

import argparse
import copy
import csv
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_atq import ATQSACLoss, SobolNormalSampler
from torchrl_atq.recipes.training.update import SACUpdate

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
    actor = ProbabilisticActor(
        TensorDictModule(net, ["observation"], ["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=spec,
        distribution_class=TanhNormal,
    ).to(device)
    qvalue = ValueOperator(QNet(), in_keys=["observation", "action"]).to(device)
    return actor, qvalue


def make_batch(n, device):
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
        device=device,
    )


# ---------------------------------------------------------------------- plain PyTorch SAC (CleanRL style)
class PlainSAC:
    """CleanRL's ``sac_continuous_action.py`` update without TorchRL: the same sizes, one actor and
    ``critics`` Q networks, the actor and alpha updated every step, Polyak targets (foreach lerp)."""

    def __init__(self, critics: int, device):
        def mlp(i, o):
            return nn.Sequential(
                nn.Linear(i, CELLS), nn.ReLU(), nn.Linear(CELLS, CELLS), nn.ReLU(), nn.Linear(CELLS, o)
            ).to(device)

        self.actor = mlp(OBS, 2 * ACT)
        self.qs = [mlp(OBS + ACT, 1) for _ in range(critics)]
        self.targets = [copy.deepcopy(q) for q in self.qs]
        self.log_alpha = torch.zeros(1, device=device, requires_grad=True)
        self.q_params = [p for q in self.qs for p in q.parameters()]
        self.t_params = [p for q in self.targets for p in q.parameters()]
        self.q_opt = torch.optim.Adam(self.q_params, lr=3e-4)
        self.a_opt = torch.optim.Adam(self.actor.parameters(), lr=3e-4)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=3e-4)

    def sample(self, obs):
        loc, log_std = self.actor(obs).chunk(2, -1)
        std = F.softplus(log_std) + 1e-4
        u = loc + std * torch.randn_like(loc)
        a = torch.tanh(u)
        logp = (-0.5 * ((u - loc) / std) ** 2 - std.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
        logp = logp - (2 * (math.log(2) - u - F.softplus(-2 * u))).sum(-1)
        return a, logp

    def step(self, td):
        obs, act, nobs = td["observation"], td["action"], td["next", "observation"]
        rew, done = td["next", "reward"].squeeze(-1), td["next", "terminated"].squeeze(-1).float()
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            na, nlogp = self.sample(nobs)
            x = torch.cat([nobs, na], -1)
            nq = torch.stack([t(x).squeeze(-1) for t in self.targets]).min(0).values - alpha * nlogp
            y = rew + 0.99 * (1 - done) * nq
        x = torch.cat([obs, act], -1)
        q_loss = sum(F.mse_loss(q(x).squeeze(-1), y) for q in self.qs)
        self.q_opt.zero_grad()
        q_loss.backward()
        self.q_opt.step()
        a, logp = self.sample(obs)
        x = torch.cat([obs, a], -1)
        min_q = torch.stack([q(x).squeeze(-1) for q in self.qs]).min(0).values
        a_loss = (alpha * logp - min_q).mean()
        self.a_opt.zero_grad()
        a_loss.backward()
        self.a_opt.step()
        alpha_loss = (-self.log_alpha.exp() * (logp.detach() - ACT)).mean()
        self.alpha_opt.zero_grad()
        alpha_loss.backward()
        self.alpha_opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(self.t_params, self.q_params, 0.005)


# ---------------------------------------------------------------------- configurations
def sacloss_step(actor, qvalue, critics, batch):
    """TorchRL's SACLoss with one Adam over loss.parameters() and SoftUpdate (the sota-implementations way)."""
    loss = SACLoss(actor, qvalue, num_qvalue_nets=critics)
    loss.make_value_estimator(gamma=0.99)
    optim = torch.optim.Adam(loss.parameters(), lr=3e-4)
    updater = SoftUpdate(loss, eps=0.995)

    def step():
        out = loss(batch)
        optim.zero_grad(set_to_none=True)
        (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
        optim.step()
        updater.step()

    return step


def atq_loss(
    actor, qvalue, critics, n, dtype=None, chunk_rows="auto", estimator="qmc", critic_call="auto", deactivate_vmap=False
):
    b = int(math.log2(n))
    sampler = SobolNormalSampler(estimator=estimator, max_level=max(b + 1, 1), base_level=b)
    dtype = None if dtype in ("float32", "tf32") else dtype
    loss = ATQSACLoss(
        actor,
        qvalue,
        sampler=sampler,
        num_qvalue_nets=critics,
        actor_critic_dtype=dtype,
        actor_chunk_rows=chunk_rows,
        actor_critic_call=critic_call,
        deactivate_vmap=deactivate_vmap,
    )
    loss.make_value_estimator(gamma=0.99)
    return loss


def recipe_step(loss, batch, tf32=False, **kwargs):
    update = SACUpdate(loss, **kwargs)
    if not tf32:
        return lambda: update(batch)

    def step():  # TF32 matmuls (CUDA) for this configuration only
        torch.backends.cuda.matmul.allow_tf32 = True
        try:
            update(batch)
        finally:
            torch.backends.cuda.matmul.allow_tf32 = False

    return step


def time_rounds(configs: dict, rounds: int, warmup: int) -> dict:
    """Median and min ms of each config over interleaved rounds (one call of each per round)."""

    def sync():
        if torch.cuda.is_initialized():
            torch.cuda.synchronize()

    for fn in configs.values():
        for _ in range(warmup):
            fn()
    times = {name: [] for name in configs}
    for _ in range(rounds):
        for name, fn in configs.items():
            sync()
            t0 = time.perf_counter()
            fn()
            sync()
            times[name].append(time.perf_counter() - t0)
    return {name: (statistics.median(t) * 1e3, min(t) * 1e3, t) for name, t in times.items()}


def matmul_gflops(rows, dtype, repeats=20):
    x = torch.randn(rows, CELLS, dtype=dtype)
    w = torch.randn(CELLS, CELLS, dtype=dtype)
    for _ in range(3):
        x @ w
    t0 = time.perf_counter()
    for _ in range(repeats):
        x @ w
    return 2 * rows * CELLS * CELLS / ((time.perf_counter() - t0) / repeats) / 1e9


def write_csv(path, rows):
    if not rows:
        return
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {path}")


def write_markdown(path, rows, title):
    if not rows:
        return
    keys = list(rows[0])
    lines = [f"### {title}", "", "| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(str(r[k]) for k in keys) + " |" for r in rows]
    Path(path).write_text("\n".join(lines) + "\n")
    print(f"wrote {path}")


def print_table(rows):
    keys = list(rows[0])
    print(" | ".join(f"{k:>12}" for k in keys))
    for r in rows:
        print(" | ".join(f"{str(r[k]):>12}" for k in keys), flush=True)


# ---------------------------------------------------------------------- modes
def main_cost(args, device, out):
    rows = []
    for critics in args.critics:
        torch.manual_seed(0)
        batch = make_batch(args.batch, device)
        actor, qvalue = make_modules(device)
        plain = PlainSAC(critics, device)
        configs = {
            "plain_pytorch_sac": lambda: plain.step(batch),
            "torchrl_sacloss": sacloss_step(actor, qvalue, critics, batch),
            "recipe_sac": recipe_step(atq_loss(actor, qvalue, critics, 1, estimator="sac"), batch),
            # SACLoss with deactivate_vmap=True: its critic loss calls the critics one by one
            "recipe_sac_novmap": recipe_step(
                atq_loss(actor, qvalue, critics, 1, estimator="sac", deactivate_vmap=True), batch
            ),
        }
        for n in args.points:
            for dtype in args.dtypes:
                for call in args.critic_calls:
                    name = f"atq_n{n}_{dtype}" + (f"_{call}" if len(args.critic_calls) > 1 else "")
                    loss = atq_loss(actor, qvalue, critics, n, dtype, critic_call=call)
                    configs[name] = recipe_step(loss, batch, tf32=dtype == "tf32")
        rounds = args.rounds if critics <= 2 else max(3, args.rounds // 2)
        res = time_rounds(configs, rounds, args.warmup)
        sac_rounds = res["torchrl_sacloss"][2]
        plain_ms = res["plain_pytorch_sac"][0]
        for name, (med, mn, ts) in res.items():
            ratio = statistics.median(t / s for t, s in zip(ts, sac_rounds, strict=True))
            n = int(name.split("_n")[1].split("_")[0]) if name.startswith("atq_n") else 1
            rows.append(
                {
                    "critics": critics,
                    "update": name,
                    "n": n,
                    "update_ms": round(med, 2),
                    "min_ms": round(mn, 2),
                    "x_sacloss": round(ratio, 3),
                    "x_plain": round(med / plain_ms, 3),
                    "rounds": rounds,
                }
            )
        print_table([r for r in rows if r["critics"] == critics])
    ceil = []
    for rows_n in sorted({args.batch * n for n in args.points} | {4096}):
        ceil.append(
            {
                "rows": rows_n,
                "fp32_gflops": round(matmul_gflops(rows_n, torch.float32), 1),
                "bf16_gflops": round(matmul_gflops(rows_n, torch.bfloat16), 1),
            }
        )
    print("\nmatmul ceiling [rows, 256] x [256, 256]:")
    print_table(ceil)
    write_csv(out / "update_cost.csv", rows)
    write_csv(out / "matmul_ceiling.csv", ceil)
    write_markdown(out / "update_cost.md", rows, f"Update cost ({device}, batch {args.batch}, 256x256)")
    write_markdown(out / "matmul_ceiling.md", ceil, f"Matmul ceiling ({device})")
    print("\nGoals (one thread, ratios to TorchRL SACLoss in the same rounds):")
    goals = {16: 1.3, 64: 2.5, 256: 8.0, 1024: 30.0}
    for r in rows:
        if r["critics"] == 2 and r["update"].startswith("atq_n") and r["n"] in goals:
            print(f"  {r['update']}: {r['x_sacloss']:.2f}x SACLoss (goal <= {goals[r['n']]})")
        if r["update"].startswith("recipe_sac"):
            print(f"  {r['update']} ({r['critics']} critics): {r['x_plain']:.2f}x plain PyTorch SAC (goal <= 1.0)")


def main_chunk_sweep(args, device, out):
    torch.manual_seed(0)
    batch = make_batch(args.batch, device)
    actor, qvalue = make_modules(device)
    rows = []
    for n in args.points:
        for dtype in args.dtypes:
            configs = {}
            for c in args.chunk_sweep:
                loss = atq_loss(actor, qvalue, args.critics[0], n, dtype, chunk_rows=c or None)
                configs[c] = recipe_step(loss, batch)
            res = time_rounds(configs, args.rounds, args.warmup)
            for c, (med, mn, _) in res.items():
                rows.append(
                    {
                        "n": n,
                        "dtype": dtype,
                        "chunk_rows": c or "none",
                        "update_ms": round(med, 2),
                        "min_ms": round(mn, 2),
                    }
                )
            print_table([r for r in rows if r["n"] == n and r["dtype"] == dtype])
    write_csv(out / "chunk_sweep.csv", rows)


def memory_probe(n, dtype, chunk_rows, critics, batch_size):
    """Peak RSS growth (MiB) of one update at n points over the peak after updates at n = 1."""
    torch.manual_seed(0)
    batch = make_batch(batch_size, torch.device("cpu"))
    actor, qvalue = make_modules("cpu")
    small = recipe_step(atq_loss(actor, qvalue, critics, 1, dtype, chunk_rows), batch)
    big = recipe_step(atq_loss(actor, qvalue, critics, n, dtype, chunk_rows), batch)
    for _ in range(3):
        small()
    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    big()
    return (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - base) / 1024


def main_memory(args, out):
    """Peak RSS added by the actor term, with glibc's default malloc settings and with its mmap
    threshold at 64 KiB (``MALLOC_MMAP_THRESHOLD_=65536``: freed blocks go back to the OS at once, so
    the peak is the memory actually live; with the defaults, freed [rows, 256] blocks stay in the
    process heap and the RSS peak also counts fragmentation)."""
    rows = []
    for n in args.points:
        for dtype in args.dtypes:
            for chunk in ("auto", "none"):
                for malloc in ("default", "mmap_threshold_64k"):
                    env = dict(os.environ)
                    if malloc != "default":
                        env["MALLOC_MMAP_THRESHOLD_"] = "65536"
                    cmd = [
                        sys.executable,
                        __file__,
                        "--memory-probe",
                        str(n),
                        dtype,
                        chunk,
                        str(args.critics[0]),
                        str(args.batch),
                        "--threads",
                        str(args.threads),
                    ]
                    res = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env)
                    mib = float(res.stdout.split()[-1])
                    rows.append(
                        {
                            "n": n,
                            "batch": args.batch,
                            "critics": args.critics[0],
                            "dtype": dtype,
                            "chunk_rows": chunk,
                            "malloc": malloc,
                            "peak_rss_added_mib": round(mib, 1),
                        }
                    )
                    print(rows[-1], flush=True)
    write_csv(out / "memory.csv", rows)
    write_markdown(out / "memory.md", rows, "Peak RSS added by one update at n points over one at n = 1")


def main_compile(args, device, out):
    torch.manual_seed(0)
    batch = make_batch(args.batch, device)
    actor, qvalue = make_modules(device)
    rows = []
    cases = [("sac", 1, None)] + [("qmc", n, dt) for n in args.points for dt in args.dtypes]
    # on CUDA also CUDA graphs (inductor's reduce-overhead mode): fixed n, so the shapes are static
    modes = ["default"] + (["reduce-overhead"] if device.type == "cuda" else [])
    for (estimator, n, dtype), mode, scope in [(c, m, s) for c in cases for m in modes for s in args.compile_scopes]:
        torch._dynamo.reset()  # each case compiles from scratch: its compile time is its own
        eager = SACUpdate(atq_loss(actor, qvalue, args.critics[0], n, dtype, estimator=estimator))
        compiled = SACUpdate(
            atq_loss(actor, qvalue, args.critics[0], n, dtype, estimator=estimator),
            compile=True,
            compile_mode=mode,
            compile_scope=scope,
        )
        t0 = time.perf_counter()
        compiled(batch)
        if device.type == "cuda":
            torch.cuda.synchronize()
        compile_s = time.perf_counter() - t0
        res = time_rounds({"eager": lambda: eager(batch), "compiled": lambda: compiled(batch)}, args.rounds, 2)
        saved = res["eager"][0] - res["compiled"][0]
        rows.append(
            {
                "estimator": estimator,
                "n": n,
                "dtype": dtype or "float32",
                "mode": mode,
                "scope": scope,
                "compile_s": round(compile_s, 1),
                "eager_ms": round(res["eager"][0], 2),
                "compiled_ms": round(res["compiled"][0], 2),
                "speedup": round(res["eager"][0] / res["compiled"][0], 3),
                "updates_to_pay_back": round(compile_s * 1e3 / saved) if saved > 0 else "never",
            }
        )
        print(rows[-1], flush=True)
    write_csv(out / "compile.csv", rows)
    write_markdown(out / "compile.md", rows, f"torch.compile of the update ({device})")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--points", type=int, nargs="+", default=[1, 16, 64, 256, 1024])
    parser.add_argument("--critics", type=int, nargs="+", default=[2, 10])
    parser.add_argument(
        "--dtypes",
        nargs="+",
        default=["float32", "bfloat16"],
        choices=["float32", "bfloat16", "float16", "tf32"],
        help="actor-term critic precision; tf32 = float32 with TF32 matmuls (CUDA)",
    )
    parser.add_argument(
        "--critic-calls",
        nargs="+",
        default=["auto"],
        choices=["auto", "loop", "vmap"],
        help="ATQSACLoss actor_critic_call (vmap vs one call per critic)",
    )
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--out", default="benchmarks/results")
    parser.add_argument("--chunk-sweep", type=int, nargs="+", help="rows per chunk to compare (0: no chunking)")
    parser.add_argument("--memory", action="store_true", help="peak RSS added by the actor term (subprocesses)")
    parser.add_argument("--memory-probe", nargs=5, help=argparse.SUPPRESS)
    parser.add_argument("--compile", action="store_true", help="torch.compile of the update: compile time, speedup")
    parser.add_argument(
        "--compile-scopes",
        nargs="+",
        default=["loss", "update"],
        choices=["loss", "update"],
        help="with --compile: what is compiled (SACUpdate's compile_scope)",
    )
    args = parser.parse_args(argv)
    for n in args.points:
        if n < 1 or n & (n - 1):
            parser.error(f"--points must be powers of two, got {n}")
    torch.set_num_threads(args.threads)
    if args.memory_probe:
        n, dtype, chunk, critics, batch = args.memory_probe
        print(memory_probe(int(n), dtype, None if chunk == "none" else chunk, int(critics), int(batch)))
        return 0
    device = torch.device(args.device)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    print(
        f"device={device} threads={args.threads} batch={args.batch} torch={torch.__version__} "
        f"cpu={platform.processor() or platform.machine()} load={os.getloadavg()[0]:.2f}"
    )
    if args.chunk_sweep:
        main_chunk_sweep(args, device, out)
    elif args.memory:
        main_memory(args, out)
    elif args.compile:
        main_compile(args, device, out)
    else:
        main_cost(args, device, out)
    print(f"load at the end: {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
