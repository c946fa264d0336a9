"""Why the compiled ATQ update does not pay on some CPUs: inductor's vectorized store of boolean masks.

The backward of a ReLU needs to know where its input was positive. When a graph is compiled,
AOTAutograd's partitioner usually saves that as a boolean mask from the forward, and inductor's C++
backend writes the mask with ``VecMask<float, 1>::store(bool*)``. In torch 2.13 that store converts
the float mask to bytes lane by lane on the stack (a ``rep stos`` and two 32-iteration scalar loops
per 8 values on AVX2), so a kernel that is one load and one store in eager PyTorch runs ~10-20x
slower compiled. ATQ's actor term evaluates the critics on ``n x N`` rows, so its masks are ``n``
times larger than SAC's and the slow store eats what compiling saves.

This script times, on ``[rows, 64]`` float32 inputs and one thread: ``x <= 0`` (a boolean store), a
ReLU (a float store), and both together (the forward kernel of a ReLU whose mask is saved), eagerly,
compiled, and compiled with ``options={"cpp.simdlen": 1}`` (inductor's scalar code, which GCC
auto-vectorizes itself). It prints a table and writes ``inductor_mask_store.csv`` under --out.

Usage::

    python benchmarks/inductor_mask_store.py --rows 1024 4096 --out benchmarks/results/loop_cost
"""

from __future__ import annotations

import argparse
import csv
import statistics
import time
from pathlib import Path

import torch
from loop_cost import machine  # the loop benchmark's machine line (lscpu model, torch, threads)

KERNELS = {
    "mask x<=0 (bool store)": lambda x: x <= 0,
    "relu (float store)": torch.relu,
    "relu + its mask": lambda x: (torch.relu(x), torch.relu(x) <= 0),
}
MODES = ("eager", "compiled", "compiled, cpp.simdlen=1")


def as_tuple(out) -> tuple:
    return out if isinstance(out, tuple) else (out,)


def build(fn, mode: str):
    if mode == "eager":
        return fn
    options = {"cpp.simdlen": 1} if "simdlen" in mode else None
    return torch.compile(fn, options=options, dynamic=False)


def time_us(fn, x, calls: int, rounds: int) -> float:
    for _ in range(20):
        fn(x)
    per_round = []
    for _ in range(rounds):
        start = time.perf_counter()
        for _ in range(calls):
            fn(x)
        per_round.append((time.perf_counter() - start) / calls * 1e6)
    return statistics.median(per_round)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rows", type=int, nargs="+", default=[1024, 4096])
    parser.add_argument("--features", type=int, default=64)
    parser.add_argument("--calls", type=int, default=500)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"machine: {machine()}, cpu capability {torch.backends.cpu.get_cpu_capability()}")
    rows = []
    for n_rows in args.rows:
        x = torch.randn(n_rows, args.features)
        for name, fn in KERNELS.items():
            times = {}
            for mode in MODES:
                compiled = build(fn, mode)
                ref, out = fn(x), compiled(x)
                for r, o in zip(as_tuple(ref), as_tuple(out), strict=True):
                    if not torch.equal(r, o):
                        raise RuntimeError(f"{mode} {name} differs from eager at {n_rows} rows")
                times[mode] = time_us(compiled, x, args.calls, args.rounds)
                rows.append(
                    {
                        "rows": n_rows,
                        "features": args.features,
                        "kernel": name,
                        "mode": mode,
                        "us_per_call": round(times[mode], 1),
                        "x_eager": round(times[mode] / times["eager"], 2),
                    }
                )
            cells = ", ".join(f"{m} {times[m]:.1f} us ({times[m] / times['eager']:.1f}x)" for m in MODES)
            print(f"{n_rows:>6} x {args.features}  {name:<24} {cells}")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        path = args.out / "inductor_mask_store.csv"
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
