"""What a checkpoint costs at the paper's scale: a full replay buffer of the online recipe, per task.

A 1M-frame run (``experiment=fig2``) checkpoints every ``checkpoint.interval_frames`` (50k) and on
SLURM's warning signal, ``signal_delay_s`` before its time limit; each checkpoint holds the replay
buffer. For every task this builds what ``sota_scripts/atq_sac_online.py`` builds (Hydra compose of
``conf/online/online.yaml`` with ``env=<task>``: the env's sizes, the 256x256 networks, the loss, Adam, the
scheduler, the replay buffer of ``replay_buffer.size`` transitions with the entries the recipe
stores), fills the buffer with ``--transitions`` rows (a real rollout of random actions, repeated),
and times:

* ``save_s``: the recipe's checkpoint (:class:`torchrl_atq.recipes.run.checkpoint.Checkpointer`, what a
  stopped run writes before it exits; it flushes its files to the disk before it returns), then
  ``sync_s``: an ``os.sync()`` after it (what the save left in the page cache);
* ``load_s``: loading it into a new buffer and new modules, as a resumed or requeued run does; the
  loaded buffer is then compared with the saved one, row for row (``verified``);
* the size on disk, RAM bytes per transition and the peak resident memory of the process, after the
  save (one buffer, what a training run holds) and at the end (two buffers).

One task per subprocess (its own peak memory). Each checkpoint is written under ``--scratch`` and
removed after it is measured. Prints a table and writes ``--out``/checkpoint_cost.csv.

    python benchmarks/checkpoint_cost.py --out benchmarks/results/checkpoint          # 6 tasks x 1M, ~10 min
    python benchmarks/checkpoint_cost.py --tasks hopper --transitions 100000          # one small check
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
TASKS = ("hopper", "halfcheetah", "ant", "walker2d", "humanoidstandup", "humanoid")  # experiment=fig2
COLUMNS = (
    "task",
    "env",
    "obs_dim",
    "action_dim",
    "transitions",
    "ram_bytes_per_transition",
    "buffer_ram_mb",
    "checkpoint_disk_mb",
    "state_pt_mb",
    "fill_s",
    "save_s",
    "sync_s",
    "save_mb_per_s",
    "load_s",
    "verified",
    "peak_rss_after_save_mb",
    "peak_rss_mb",
)


def _du(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def _build(cfg):
    from torchrl_atq.recipes.factories import (
        make_loss_module,
        make_models,
        make_online_replay_buffer,
        make_scheduler,
        make_update,
    )
    from torchrl_atq.recipes.training.envs import env_specs, make_env

    env = make_env(cfg.env.name)
    specs = env_specs(env)
    actor, qvalue = make_models(cfg, specs)
    loss = make_loss_module(cfg, actor, qvalue)
    objects = {"loss": loss, "update": make_update(cfg, loss), "scheduler": make_scheduler(cfg, loss)}
    return env, specs, {k: v for k, v in objects.items() if v is not None}, make_online_replay_buffer(cfg)


def measure_task(task: str, transitions: int, scratch: Path) -> dict:
    """One task, in this process: fill, save, sync, load, compare."""
    from hydra import compose, initialize_config_dir

    from torchrl_atq.recipes.config import resume_metadata
    from torchrl_atq.recipes.factories import replay_keys
    from torchrl_atq.recipes.run.checkpoint import Checkpointer

    torch.set_num_threads(1)
    with initialize_config_dir(config_dir=str(ROOT / "conf" / "online"), version_base=None):
        cfg = compose("online", overrides=[f"env={task}", f"replay_buffer.size={transitions}"])
    env, specs, objects, rb = _build(cfg)
    t0 = time.perf_counter()
    chunk = env.rollout(1000, break_when_any_done=False)  # random actions, auto-reset
    chunk = chunk.select(*replay_keys(objects["loss"]), strict=False).reshape(-1)
    while len(rb) < transitions:
        rb.extend(chunk[: transitions - len(rb)])
    fill_s = time.perf_counter() - t0
    env.close()
    row_bytes = sum(t[0].numel() * t.element_size() for t in chunk.values(True, True))

    root = Path(tempfile.mkdtemp(prefix=f"ckpt-{task}-", dir=scratch))
    try:
        ckpt = Checkpointer(root / "checkpoints", metadata=resume_metadata(cfg, specs, recipe="online"))
        t0 = time.perf_counter()
        path = ckpt.save(transitions, objects, buffers={"replay_buffer": rb}, counters={"frames": transitions})
        save_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        os.sync()
        sync_s = time.perf_counter() - t0
        rss_after_save = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        disk = _du(path)

        _, _, fresh, loaded = _build(cfg)
        t0 = time.perf_counter()
        ckpt.load(path, fresh, buffers={"replay_buffer": loaded})
        load_s = time.perf_counter() - t0
        verified = len(loaded) == len(rb)
        step = 100_000
        for start in range(0, len(rb), step):
            end = min(start + step, len(rb))
            verified = verified and bool((loaded.storage[start:end] == rb.storage[start:end]).all())
        saved = dict(objects["loss"].named_parameters()) | dict(objects["loss"].named_buffers())
        again = dict(fresh["loss"].named_parameters()) | dict(fresh["loss"].named_buffers())
        verified = verified and saved.keys() == again.keys() and all(torch.equal(saved[k], again[k]) for k in saved)
        state_pt = (path / "state.pt").stat().st_size
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return {
        "task": task,
        "env": cfg.env.name,
        "obs_dim": specs["obs_dim"],
        "action_dim": int(specs["action_spec"].shape[-1]),
        "transitions": transitions,
        "ram_bytes_per_transition": row_bytes,
        "buffer_ram_mb": round(row_bytes * transitions / 2**20, 1),
        "checkpoint_disk_mb": round(disk / 2**20, 1),
        "state_pt_mb": round(state_pt / 2**20, 2),
        "fill_s": round(fill_s, 2),
        "save_s": round(save_s, 2),
        "sync_s": round(sync_s, 2),
        "save_mb_per_s": round(disk / 2**20 / (save_s + sync_s), 1),
        "load_s": round(load_s, 2),
        "verified": verified,
        "peak_rss_after_save_mb": round(rss_after_save / 1024, 1),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    parser.add_argument("--transitions", type=int, default=1_000_000, help="rows in the buffer (default: 1M)")
    parser.add_argument("--scratch", type=Path, default=None, help="where checkpoints are written (default: tmp)")
    parser.add_argument("--out", type=Path, default=None, help="directory for checkpoint_cost.csv")
    parser.add_argument("--one", default=None, help=argparse.SUPPRESS)  # a child: measure this task, print JSON
    args = parser.parse_args(argv)
    if args.transitions < 1000:
        parser.error(f"--transitions must be >= 1000, got {args.transitions}")
    scratch = args.scratch or Path(tempfile.gettempdir())
    scratch.mkdir(parents=True, exist_ok=True)
    if args.one:
        print("RESULT " + json.dumps(measure_task(args.one, args.transitions, scratch)), flush=True)
        return

    from loop_cost import machine

    torch.set_num_threads(1)  # as in the children
    print(machine(), flush=True)
    free = shutil.disk_usage(scratch).free / 2**30
    print(f"checkpoints written under {scratch} ({free:.0f} GiB free), one task per process", flush=True)
    rows = []
    for task in args.tasks:
        cmd = [
            sys.executable,
            __file__,
            "--one",
            task,
            "--transitions",
            str(args.transitions),
            "--scratch",
            str(scratch),
        ]
        out = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
        result = [line for line in out.stdout.splitlines() if line.startswith("RESULT ")]
        if out.returncode != 0 or not result:
            print(f"{task}: failed (exit {out.returncode})\n{out.stderr[-3000:]}", flush=True)
            continue
        rows.append(json.loads(result[-1][len("RESULT ") :]))
        r = rows[-1]
        print(
            f"{r['env']:<20} obs {r['obs_dim']:>3} act {r['action_dim']:>2}  {r['transitions']:>8} rows "
            f"{r['ram_bytes_per_transition']:>5} B/row  RAM {r['buffer_ram_mb']:>8.1f} MB  disk "
            f"{r['checkpoint_disk_mb']:>8.1f} MB  save {r['save_s']:>6.2f} s + sync {r['sync_s']:>6.2f} s "
            f"({r['save_mb_per_s']:>6.1f} MB/s)  load {r['load_s']:>6.2f} s  verified {r['verified']}  "
            f"peak RSS {r['peak_rss_after_save_mb']:>8.1f} MB after the save, {r['peak_rss_mb']:>8.1f} MB",
            flush=True,
        )
    if args.out and rows:
        args.out.mkdir(parents=True, exist_ok=True)
        with open(args.out / "checkpoint_cost.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=COLUMNS)
            writer.writeheader()
            writer.writerows(rows)
        print(f"wrote {args.out / 'checkpoint_cost.csv'}")


if __name__ == "__main__":
    main()
