"""The whole online job, by phase: the recipe against a plain PyTorch + Gymnasium SAC loop, in one process.

Both arms run the same job at the CPU-study sizes (``conf/online/experiment/cpu_study_halfcheetah.yaml``):
HalfCheetah-v5, 64x64 networks, batch 128, ``--random-frames`` uniform random actions, then one update
per collected frame (100 frames per batch), ``--eval-episodes`` deterministic evaluation episodes every
``--eval-interval`` frames (``--eval-envs`` of them side by side, one batched policy call per step), a
checkpoint every 5k frames (the recipe; the plain loop has none), CSV scalars every 1000 frames. The
recipe arms are the real ``sota_scripts/atq_sac_online.py`` ``train`` (Hydra compose of the preset),
timed by wrapping what it calls: the collector's iteration (env steps, policy, the collector's tensordict
work), ``replay_buffer.extend`` / ``sample``, the update step, ``evaluate``, logging (``RunContext.log``
/ ``record_eval``), checkpoints; ``other`` is the loop's own remaining time (metric averaging, scheduler,
episode bookkeeping). The plain arm is a CleanRL-style loop written here: ``gymnasium`` stepping, a
preallocated tensor buffer, the same SAC update rule (two critics with Polyak targets 0.995, min-double-Q
target with the entropy term, tanh-Gaussian actor, learned alpha with target entropy -|A|; Adam lr 3e-4,
alpha lr 1e-3, gamma 0.99).

Arms: ``plain`` (plain SAC), ``sac`` (the recipe, estimator=sac), ``atq_b1`` (the recipe, ATQ with the
base level fixed at b=1 of M=5: 8.25 evaluated points per update on average), ``qmc32`` (the recipe, plain
QMC with 32 points), ``td3`` and ``ddpg`` (the recipe, ``algo=td3`` / ``algo=ddpg``: the same loop,
networks, batch, random frames and evaluation as the SAC arm; their own losses, exploration noise and, for
TD3, the actor and targets every 2nd update; the goal: at most SAC's time per frame). Printed: seconds per
1000 frames by phase for each arm, the ratios to the plain loop and to the recipe's SAC, per-step and
per-update costs; written: ``--out``/loop_cost.csv (one row per arm and phase). Every arm runs
``--rounds`` times, the arms interleaved round by round, and the medians are reported: on a shared 2-core
VM one run's times can drift by 30% within minutes.
Goals are printed as measured, never asserted.

    python benchmarks/loop_cost.py --out benchmarks/results/loop_cost            # ~15 min on the AMD EPYC (2 rounds)
    python benchmarks/loop_cost.py --arms plain sac --frames 15000 --profile sac  # + a cProfile of the recipe
    python benchmarks/loop_cost.py --arms sac td3 ddpg                            # TD3 and DDPG against SAC
"""

from __future__ import annotations

import argparse
import contextlib
import cProfile
import csv
import importlib.util
import io
import math
import platform
import pstats
import subprocess
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
PHASES = (
    "collection",
    "replay_extend",
    "replay_sample",
    "first_updates",
    "update",
    "evaluation",
    "logging",
    "checkpoint",
    "other",
)
#: the first update calls, timed apart: a compiled arm compiles (and recompiles once) in them
FIRST_UPDATES = 3
RECIPE_ARMS = {
    "sac": ["estimator=sac"],
    "sac_compiled": ["estimator=sac", "compile.compile=true"],
    "atq_b1": ["estimator=atq", "estimator.base_level=1"],
    "atq_b1_compiled": ["estimator=atq", "estimator.base_level=1", "compile.compile=true"],
    "qmc32": ["estimator=qmc", "estimator.base_level=5"],
    # the online registry's off-policy algorithms at the SAC arm's sizes (the preset's networks, batch, frames)
    "td3": ["algo=td3"],
    "ddpg": ["algo=ddpg"],
}


class PhaseClock:
    """Seconds spent per phase (``with clock("update"): ...``), with call counts."""

    def __init__(self) -> None:
        self.seconds: dict[str, float] = defaultdict(float)
        self.calls: dict[str, int] = defaultdict(int)

    @contextlib.contextmanager
    def __call__(self, phase: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[phase] += time.perf_counter() - t0
            self.calls[phase] += 1

    def wrap(self, phase: str, fn):
        def timed(*args, **kwargs):
            with self(phase):
                return fn(*args, **kwargs)

        return timed


# ---------------------------------------------------------------------------------------- the recipe
class _TimedCollector:
    """The recipe's collector, its iteration timed as ``collection``; everything else passed through."""

    def __init__(self, collector, clock: PhaseClock) -> None:
        self._collector, self._clock = collector, clock

    def __iter__(self):
        it = iter(self._collector)
        while True:
            with self._clock("collection"):
                try:
                    batch = next(it)
                except StopIteration:
                    return
            yield batch

    def __getattr__(self, name):
        return getattr(self._collector, name)


class _FirstCallsApart:
    """The update step, its first :data:`FIRST_UPDATES` calls timed as ``first_updates`` (where a compiled
    arm compiles), the others as ``update``."""

    def __init__(self, step, clock: PhaseClock) -> None:
        self._step, self._clock, self._calls = step, clock, 0

    def __call__(self, batch):
        self._calls += 1
        with self._clock("first_updates" if self._calls <= FIRST_UPDATES else "update"):
            return self._step(batch)


def run_recipe(arm: str, args, work: Path, profile: bool = False) -> dict:
    from hydra import compose, initialize_config_dir

    from torchrl_atq.recipes.run.run_context import RunContext

    spec = importlib.util.spec_from_file_location(f"atq_sac_online_{arm}", ROOT / "sota_scripts" / "atq_sac_online.py")
    script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(script)
    overrides = [
        "experiment=cpu_study_halfcheetah",
        *RECIPE_ARMS[arm],
        f"seed={args.seed}",
        f"collector.total_frames={args.frames}",
        f"collector.init_random_frames={args.random_frames}",
        f"eval.interval_frames={args.eval_interval}",
        f"eval.episodes={args.eval_episodes}",
        f"eval.num_envs={args.eval_envs}",
        f"collector.num_envs={args.collector_envs}",
        "checkpoint.interval_frames=5000",
        "checkpoint.keep=1",
        "progress_bar=false",
        "num_threads=1",
        *args.recipe_overrides,
    ]
    with initialize_config_dir(config_dir=str(ROOT / "conf" / "online"), version_base="1.3"):
        cfg = compose("online", overrides=overrides)
    clock = PhaseClock()
    real = {name: getattr(script, name) for name in ("make_collector", "make_online_replay_buffer", "make_update_step")}
    real_evaluate = script.evaluate

    def make_collector(*a, **k):
        return _TimedCollector(real["make_collector"](*a, **k), clock)

    def make_online_replay_buffer(*a, **k):
        rb = real["make_online_replay_buffer"](*a, **k)
        rb.extend = clock.wrap("replay_extend", rb.extend)
        rb.sample = clock.wrap("replay_sample", rb.sample)
        return rb

    def make_update_step(*a, **k):
        return _FirstCallsApart(real["make_update_step"](*a, **k), clock)

    patched = {
        "make_collector": make_collector,
        "make_online_replay_buffer": make_online_replay_buffer,
        "make_update_step": make_update_step,
        "evaluate": clock.wrap("evaluation", real_evaluate),
    }
    ctx_methods = {"log": "logging", "record_eval": "logging", "save_checkpoint": "checkpoint"}
    originals = {name: getattr(RunContext, name) for name in ctx_methods}
    for name, value in patched.items():
        setattr(script, name, value)
    for name, phase in ctx_methods.items():
        setattr(RunContext, name, _timed_method(clock, phase, originals[name]))
    torch._dynamo.reset()  # a compiled arm compiles in its own run, not on an earlier arm's cache
    profiler = cProfile.Profile() if profile else None
    try:
        t0 = time.perf_counter()
        if profiler is not None:
            profiler.enable()
        summary = script.train(cfg, work / arm)  # a new run dir per round (see main)
        if profiler is not None:
            profiler.disable()
        total = time.perf_counter() - t0
    finally:
        for name, fn in originals.items():
            setattr(RunContext, name, fn)
    loop = summary["wall_s_this_session"]  # from the clock's start (after setup) to the end
    timed = sum(clock.seconds[p] for p in PHASES if p != "other")
    clock.seconds["other"] = max(loop - timed, 0.0)
    out = _result(arm, clock, total, total - loop, summary["frames"], summary["updates"])
    out["mean_points_per_update"] = summary["mean_points_per_update"]
    out["final_eval"] = summary["best_eval"]
    if profiler is not None:
        text = io.StringIO()
        pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(35)
        out["profile"] = text.getvalue()
    return out


def _timed_method(clock, phase, fn):
    def timed(self, *a, **k):
        with clock(phase):
            return fn(self, *a, **k)

    return timed


def _result(arm, clock, total, setup, frames, updates) -> dict:
    return {
        "arm": arm,
        "total_s": total,
        "setup_s": setup,
        "frames": frames,
        "updates": updates,
        "seconds": {p: clock.seconds[p] for p in PHASES},
        "calls": {p: clock.calls[p] for p in PHASES},
    }


# ---------------------------------------------------------------------------------------- the plain loop
def _mlp(i, o, cells, depth):
    layers, d = [], i
    for _ in range(depth):
        layers += [torch.nn.Linear(d, cells), torch.nn.ReLU()]
        d = cells
    return torch.nn.Sequential(*layers, torch.nn.Linear(d, o))


class PlainActor(torch.nn.Module):
    def __init__(self, obs, act, cells, depth, low, high):
        super().__init__()
        self.net = _mlp(obs, 2 * act, cells, depth)
        self.register_buffer("half_range", torch.as_tensor((high - low) / 2, dtype=torch.float32))
        self.register_buffer("mid", torch.as_tensor((high + low) / 2, dtype=torch.float32))

    def forward(self, obs, deterministic=False):
        loc, raw = self.net(obs).chunk(2, -1)
        scale = torch.nn.functional.softplus(raw + math.log(math.e - 1)).clamp_min(1e-4)  # biased softplus
        u = loc if deterministic else loc + scale * torch.randn_like(loc)
        a = torch.tanh(u)
        logp = (-0.5 * ((u - loc) / scale) ** 2 - scale.log() - 0.5 * math.log(2 * math.pi)).sum(-1)
        logp = (
            logp - (2 * (math.log(2) - u - torch.nn.functional.softplus(-2 * u))).sum(-1) - self.half_range.log().sum()
        )
        return self.mid + self.half_range * a, logp


def run_plain(args) -> dict:
    import gymnasium as gym

    torch.manual_seed(args.seed)
    clock = PhaseClock()
    t_start = time.perf_counter()
    env, eval_env = gym.make("HalfCheetah-v5"), gym.make("HalfCheetah-v5")
    eval_envs = [eval_env] + [gym.make("HalfCheetah-v5") for _ in range(args.eval_envs - 1)]
    env.action_space.seed(args.seed)
    obs_dim, act_dim = env.observation_space.shape[0], env.action_space.shape[0]
    low, high = env.action_space.low, env.action_space.high
    cells, depth, batch = 64, 2, 128
    actor = PlainActor(obs_dim, act_dim, cells, depth, low, high)
    qs = torch.nn.ModuleList([_mlp(obs_dim + act_dim, 1, cells, depth) for _ in range(2)])
    q_targets = torch.nn.ModuleList([_mlp(obs_dim + act_dim, 1, cells, depth) for _ in range(2)])
    q_targets.load_state_dict(qs.state_dict())
    log_alpha = torch.zeros((), requires_grad=True)
    opt = torch.optim.Adam(
        [
            {"params": actor.parameters(), "lr": 3e-4},
            {"params": qs.parameters(), "lr": 3e-4},
            {"params": [log_alpha], "lr": 1e-3},
        ],
        fused=True,
    )
    target_entropy, gamma, polyak = -float(act_dim), 0.99, 0.995
    size = args.frames
    buf = {
        "obs": torch.zeros(size, obs_dim),
        "act": torch.zeros(size, act_dim),
        "rew": torch.zeros(size, 1),
        "next": torch.zeros(size, obs_dim),
        "term": torch.zeros(size, 1),
    }
    sums = defaultdict(float)
    csv_dir = Path(tempfile.mkdtemp()) / "scalars"
    csv_dir.mkdir()

    def update(b):
        with torch.no_grad():
            na, nlogp = actor(b["next"])
            nsa = torch.cat([b["next"], na], -1)
            qn = torch.min(q_targets[0](nsa), q_targets[1](nsa)) - log_alpha.exp() * nlogp.unsqueeze(-1)
            target = b["rew"] + gamma * (1 - b["term"]) * qn
        sa = torch.cat([b["obs"], b["act"]], -1)
        q_loss = sum(((q(sa) - target) ** 2).mean() for q in qs)
        a, logp = actor(b["obs"])
        sa_pi = torch.cat([b["obs"], a], -1)
        for p in qs.parameters():
            p.requires_grad_(False)
        q_pi = torch.min(qs[0](sa_pi), qs[1](sa_pi)).squeeze(-1)
        for p in qs.parameters():
            p.requires_grad_(True)
        alpha = log_alpha.exp().detach()
        actor_loss = (alpha * logp - q_pi).mean()
        alpha_loss = -(log_alpha * (logp.detach() + target_entropy)).mean()
        opt.zero_grad(set_to_none=True)
        (q_loss + actor_loss + alpha_loss).backward()
        opt.step()
        with torch.no_grad():
            for p, tp in zip(qs.parameters(), q_targets.parameters(), strict=True):
                tp.lerp_(p, 1 - polyak)
        return q_loss.detach(), actor_loss.detach(), alpha_loss.detach()

    def evaluate(n_episodes, seed):
        if args.eval_envs > 1:
            return evaluate_side_by_side(n_episodes, seed)
        rets = []
        for e in range(n_episodes):
            o, _ = eval_env.reset(seed=seed if e == 0 else None)
            done, ret = False, 0.0
            while not done:
                with torch.no_grad():
                    a, _ = actor(torch.as_tensor(o, dtype=torch.float32), deterministic=True)
                o, r, term, trunc, _ = eval_env.step(a.numpy())
                ret += float(r)
                done = term or trunc
            rets.append(ret)
        return float(np.mean(rets))

    def evaluate_side_by_side(n_episodes, seed):
        # the episodes in waves of args.eval_envs envs, one batched actor call per step (HalfCheetah
        # episodes all last 1000 steps: no env ends before the others)
        rets = []
        for first in range(0, n_episodes, args.eval_envs):
            k = min(args.eval_envs, n_episodes - first)
            o = np.stack([e.reset(seed=seed + i if first == 0 else None)[0] for i, e in enumerate(eval_envs[:k])])
            ret, done = np.zeros(k), False
            while not done:
                with torch.no_grad():
                    a, _ = actor(torch.as_tensor(o, dtype=torch.float32), deterministic=True)
                steps = [e.step(a_i) for e, a_i in zip(eval_envs[:k], a.numpy(), strict=True)]
                o = np.stack([st[0] for st in steps])
                ret += [st[1] for st in steps]
                done = any(st[2] or st[3] for st in steps)
            rets.extend(ret.tolist())
        return float(np.mean(rets))

    k = args.collector_envs
    if k > 1:  # CleanRL's layout: a Gymnasium SyncVectorEnv, the true last observation from its infos
        env.close()
        env = gym.vector.SyncVectorEnv(
            [lambda: gym.make("HalfCheetah-v5")] * k, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
        )
        env.action_space.seed(args.seed)
    setup = time.perf_counter() - t_start
    t_loop = time.perf_counter()
    obs, _ = env.reset(seed=args.seed)
    ep_ret, best = np.zeros(k) if k > 1 else 0.0, None
    for frame in range(k, args.frames + 1, k):
        with clock("collection"):
            if frame <= args.random_frames:
                act = env.action_space.sample()
            else:
                with torch.no_grad():
                    act = actor(torch.as_tensor(obs, dtype=torch.float32))[0].numpy()
            nobs, rew, term, trunc, info = env.step(act)
            if k > 1:
                rows = slice(frame - k, frame)
                ended = term | trunc
                last = nobs.copy()
                if ended.any():
                    last[ended] = np.stack(info["final_obs"][ended])
                buf["obs"][rows] = torch.as_tensor(obs, dtype=torch.float32)
                buf["act"][rows] = torch.as_tensor(act, dtype=torch.float32)
                buf["rew"][rows] = torch.as_tensor(rew, dtype=torch.float32).unsqueeze(-1)
                buf["next"][rows] = torch.as_tensor(last, dtype=torch.float32)
                buf["term"][rows] = torch.as_tensor(term, dtype=torch.float32).unsqueeze(-1)
                ep_ret += rew
                for j in np.flatnonzero(ended):
                    sums["episode_reward"] += ep_ret[j]
                    ep_ret[j] = 0.0
                obs = nobs
            else:
                i = frame - 1
                buf["obs"][i] = torch.as_tensor(obs)
                buf["act"][i] = torch.as_tensor(act)
                buf["rew"][i] = float(rew)
                buf["next"][i] = torch.as_tensor(nobs)
                buf["term"][i] = float(term)
                ep_ret += float(rew)
                obs = nobs
                if term or trunc:
                    sums["episode_reward"] += ep_ret
                    obs, _ = env.reset()
                    ep_ret = 0.0
        # as the recipe: one update per frame from the 100-frame batch that reaches the random frames
        for _ in range(sum(f > args.random_frames - 100 for f in range(frame - k + 1, frame + 1))):
            with clock("replay_sample"):
                idx = torch.randint(0, frame, (batch,))
                b = {name: v[idx] for name, v in buf.items()}
            with clock("update"):
                losses = update(b)
            with clock("other"):
                for name, value in zip(("loss_qvalue", "loss_actor", "loss_alpha"), losses, strict=True):
                    sums[name] += float(value)
        if frame % 1000 == 0:
            with clock("logging"):
                for name, value in sums.items():
                    with open(csv_dir / f"train_{name}.csv", "a") as f:
                        f.write(f"{frame},{value / 1000}\n")
                sums.clear()
        if frame % args.eval_interval == 0 or frame == args.frames:
            with clock("evaluation"):
                ret = evaluate(args.eval_episodes, args.seed + 10_000 + frame)
                best = ret if best is None else max(best, ret)
    loop = time.perf_counter() - t_loop
    out = _result("plain", clock, setup + loop, setup, args.frames, args.frames - args.random_frames + 100)
    timed = sum(out["seconds"][p] for p in PHASES)
    out["seconds"]["other"] += max(loop - timed, 0.0)
    out["mean_points_per_update"] = 1.0
    out["final_eval"] = best
    return out


# ---------------------------------------------------------------------------------------- report
def machine() -> str:
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, timeout=10).stdout
        model = next((ln.split(":", 1)[1].strip() for ln in text.splitlines() if ln.startswith("Model name")), "?")
    except (OSError, subprocess.SubprocessError):
        model = platform.processor() or "?"
    return f"{model}, torch {torch.__version__}, {torch.get_num_threads()} thread(s)"


def _per_update_ms(r: dict) -> float:
    """Milliseconds per update after the first ones (a compiled arm's steady cost)."""
    return 1000 * r["seconds"]["update"] / max(r["calls"]["update"], 1)


def _steady_total(r: dict) -> float:
    """The whole job with its first updates at the steady per-update cost: without compiling."""
    c = r["calls"]["first_updates"]
    return r["total_s"] - r["seconds"]["first_updates"] + c * _per_update_ms(r) / 1000


def report(results: list[dict], out: Path | None, eval_envs: int = 1, collector_envs: int = 1) -> list[dict]:
    rows = []
    by_arm = {r["arm"]: r for r in results}
    print(f"\nmachine: {machine()}; envs side by side: {collector_envs} collected, {eval_envs} evaluated")
    header = ["phase"] + [r["arm"] for r in results]
    print("\nseconds per 1000 frames (whole run; setup excluded)")
    print("| " + " | ".join(header) + " |")
    print("|" + "---|" * len(header))
    for phase in (*PHASES, "loop", "whole job"):
        cells = []
        for r in results:
            k = r["frames"] / 1000
            if phase == "loop":
                v = sum(r["seconds"].values())
            elif phase == "whole job":
                v = r["total_s"]
            else:
                v = r["seconds"][phase]
            cells.append(f"{v / k:.2f}")
            rows.append({"arm": r["arm"], "phase": phase, "seconds": round(v, 3), "s_per_1k_frames": round(v / k, 4)})
        print(f"| {phase} | " + " | ".join(cells) + " |")
    print("\nper call")
    for r in results:
        s, c = r["seconds"], r["calls"]
        per_update = _per_update_ms(r)
        per_sample = 1000 * s["replay_sample"] / max(c["replay_sample"], 1)
        per_step = 1000 * s["collection"] / max(r["frames"], 1)
        points = r["mean_points_per_update"]  # None: an algorithm without the ATQ sampler (td3, ddpg)
        print(
            f"  {r['arm']:>15}: update {per_update:.2f} ms, first {c['first_updates']} updates "
            f"{s['first_updates']:.1f} s, "
            f"replay sample {per_sample:.3f} ms, collection {per_step:.3f} ms/frame, points/update "
            f"{'n/a' if points is None else f'{points:.2f}'}, total {r['total_s']:.1f} s (compile excluded "
            f"{_steady_total(r):.1f} s), best eval {r['final_eval']:.1f}"
        )
        for key, value in (("ms_per_update", per_update), ("ms_per_sample", per_sample), ("ms_per_frame", per_step)):
            rows.append({"arm": r["arm"], "phase": key, "seconds": None, "s_per_1k_frames": round(value, 4)})
        rows.append(
            {
                "arm": r["arm"],
                "phase": "whole job, compile excluded",
                "seconds": round(_steady_total(r), 3),
                "s_per_1k_frames": round(_steady_total(r) / (r["frames"] / 1000), 4),
            }
        )
    print("\nratios (goals printed, not asserted; 'compile excluded': the first updates at the steady per-update cost)")
    if "plain" in by_arm:
        p = by_arm["plain"]
        for arm in ("sac", "sac_compiled"):
            if arm in by_arm:
                s = by_arm[arm]
                print(
                    f"  whole job, recipe {arm} / plain: {s['total_s'] / p['total_s']:.2f}x, compile excluded "
                    f"{_steady_total(s) / p['total_s']:.2f}x (goal <= 1.2x, stretch <= 1.0x)"
                )
                for phase in PHASES:
                    if p["seconds"][phase] > 0:
                        print(f"    {phase}: {s['seconds'][phase] / p['seconds'][phase]:.2f}x")
    for base_arm, pairs in (
        ("sac", (("atq_b1", 1.2), ("qmc32", 1.8), ("sac_compiled", None), ("td3", 1.0), ("ddpg", 1.0))),
        ("sac_compiled", (("atq_b1_compiled", 1.2),)),
        ("atq_b1", (("atq_b1_compiled", None),)),
    ):
        if base_arm not in by_arm:
            continue
        base = _per_update_ms(by_arm[base_arm])
        for arm, goal in pairs:
            if arm in by_arm:
                ratio = _per_update_ms(by_arm[arm]) / base
                text = f" (goal <= {goal}x)" if goal else ""
                print(f"  update, {arm} / recipe {base_arm}: {ratio:.2f}x{text}")
                rows.append(
                    {"arm": arm, "phase": f"update_vs_{base_arm}", "seconds": None, "s_per_1k_frames": round(ratio, 4)}
                )
                total = by_arm[arm]["total_s"] / by_arm[base_arm]["total_s"]
                per_frame = arm in ("td3", "ddpg")  # at the same frames: the time per frame's ratio
                text = " (time per frame; goal <= 1.0x)" if per_frame else ""
                print(f"  whole job, {arm} / recipe {base_arm}: {total:.2f}x{text}")
                if per_frame:
                    rows.append(
                        {"arm": arm, "phase": f"job_vs_{base_arm}", "seconds": None, "s_per_1k_frames": round(total, 4)}
                    )
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        path = out / "loop_cost.csv"
        with open(path, "w", newline="") as f:
            fields = ["machine", "collector_envs", "eval_envs", "arm", "phase", "seconds", "s_per_1k_frames"]
            writer = csv.DictWriter(f, fieldnames=fields)
            writer.writeheader()
            for row in rows:
                writer.writerow({"machine": machine(), "collector_envs": collector_envs, "eval_envs": eval_envs, **row})
        print(f"\nwrote {path}")
    return rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--arms", nargs="+", default=["plain", "sac", "sac_compiled", "atq_b1", "atq_b1_compiled", "qmc32"]
    )
    parser.add_argument("--frames", type=int, default=10_000)
    parser.add_argument("--random-frames", type=int, default=5_000)
    parser.add_argument("--eval-interval", type=int, default=5_000)
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument(
        "--eval-envs", type=int, default=1, help="eval envs side by side (both arms; 1: as the study presets)"
    )
    parser.add_argument(
        "--collector-envs", type=int, default=1, help="envs collected side by side (both arms; 1: as the presets)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rounds", type=int, default=2, help="repetitions of every arm, interleaved; medians reported")
    parser.add_argument("--profile", nargs="*", default=[], help="recipe arms to run under cProfile (slower)")
    parser.add_argument("--recipe-overrides", nargs="*", default=[], help="extra Hydra overrides of every recipe arm")
    parser.add_argument("--out", default=None, help="folder for loop_cost.csv")
    args = parser.parse_args(argv)
    unknown = [a for a in args.arms if a != "plain" and a not in RECIPE_ARMS]
    if unknown:
        parser.error(f"unknown arms {unknown}; accepted: plain, {', '.join(RECIPE_ARMS)}")
    torch.set_num_threads(1)
    rounds: dict[str, list[dict]] = defaultdict(list)
    with tempfile.TemporaryDirectory() as work:
        for r in range(args.rounds):  # the arms interleaved, round after round: each round under the same load
            for arm in args.arms:
                print(f"== round {r + 1}/{args.rounds}: {arm}", flush=True)
                profile = arm in args.profile and r == 0
                run_dir = Path(work) / f"round{r}"
                res = run_plain(args) if arm == "plain" else run_recipe(arm, args, run_dir, profile)
                rounds[arm].append(res)
                if "profile" in res:
                    print(res["profile"])
    results = [median_result(rounds[arm]) for arm in args.arms]
    report(results, Path(args.out) if args.out else None, eval_envs=args.eval_envs, collector_envs=args.collector_envs)


def median_result(results: list[dict]) -> dict:
    """One arm's rounds as one result: the median of every time (phase by phase), the rest from round 1."""
    out = dict(results[0])
    out["total_s"] = float(np.median([r["total_s"] for r in results]))
    out["seconds"] = {p: float(np.median([r["seconds"][p] for r in results])) for p in PHASES}
    out["rounds"] = len(results)
    return out


if __name__ == "__main__":
    main()
