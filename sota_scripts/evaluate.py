"""Evaluate a trained run: the deterministic return of its policy over N episodes, and an mp4 of one.

    python sota_scripts/evaluate.py runs/online/HalfCheetah-v5/atq/seed0/2026...   # its latest checkpoint
    python sota_scripts/evaluate.py RUN/checkpoints/step_000000050000 --episodes 20 --seed 3
    python sota_scripts/evaluate.py RUN --video cheetah.mp4 --json eval.json

The path is a run dir of ``sota_scripts/atq_sac_online.py`` (``loss=sac|crossq|tqc``) or
``atq_sac_offline.py`` (any ``algo=``: atq, sac_n, cql, iql, bc, ...): its latest checkpoint, or its
``checkpoints/`` dir, or one ``checkpoints/step_N``. The policy is rebuilt from the checkpoint's
recorded settings on the CPU (``--device`` for another) and run with ``ExplorationType.DETERMINISTIC``
(``tanh(loc)`` for the SAC actors) through the recipes' own evaluation
(:class:`~torchrl_atq.recipes.training.evaluation.GymnasiumEvalEnv` and ``evaluate``). The table lists each
episode's return and length, then their mean and std; ``--json`` writes the same numbers.

Seeds, and the run's own evaluations. The defaults are the run's evaluation settings: its episodes,
envs side by side (``eval.num_envs``: episode ``j`` in copy ``j % num_envs``, copy ``i`` seeded
``--seed + i``), step limit, and the seed its evaluation at this checkpoint used where the recipe
reseeds per evaluation:

* offline: every evaluation reseeds with ``seed + 10000 + updates``, so the default seed
  reproduces the run's evaluation at the checkpoint's update count (the final one included) to
  the last digit;
* online: the evaluation env is seeded once, ``seed + 10000 + frames`` at the run's start (0 for a
  fresh run), and each evaluation plays the next episodes of that env. The default seed,
  ``seed + 10000``, reproduces a fresh run's first evaluation exactly; a later evaluation started
  from other initial states, so this command draws a new sample of the same quantity for it.

The run's recorded evaluation at the checkpoint's step is printed under the table (``reproduced``
when the numbers are the same).

Video: ``--video PATH`` writes an mp4 of the first episode, one frame after the reset and one after
each step (``length + 1`` frames, at the env's ``render_fps``). MuJoCo renders offscreen with
``MUJOCO_GL=egl`` (set here when unset and there is no display). It needs the ``video`` extra
(``pip install -e ".[video]"``: imageio and imageio-ffmpeg) and EGL (Debian/Ubuntu: ``libegl1``,
Mesa's EGL on a headless machine). ``eval.video=true`` in either recipe writes one at each of its
evaluations (``<run dir>/videos/eval_<step>.mp4``).

A new algorithm provides, for this command:

1. its name in the checkpoint's settings (``loss.name`` online, ``algo.name`` offline: see
   ``torchrl_atq.recipes.trained_models.run_algorithm``), and models and a loss the recipes' factories
   rebuild from those settings (an offline algorithm: its module of ``torchrl_atq.recipes.algorithms``);
2. its evaluation policy, where it is more than the loss's actor (``actor_network``, which every
   algorithm of the offline registry gets): a function ``(checkpoint, device) -> policy`` registered
   with ``torchrl_atq.recipes.trained_models.register_eval_policy("<name>")``, the policy a callable from a
   TensorDict holding ``"observation"`` to one holding ``"action"``. TD3's deterministic actor needs
   nothing more; PPO returns its actor behind the observation statistics its checkpoint holds; a
   Decision Transformer a policy conditioned on the target return its run's settings name. The one
   place that asks for it is ``load_policy`` in :func:`main` below;
3. if its recipe seeds or limits its evaluations otherwise, a branch in :func:`run_eval_settings`.

A path with no recipe checkpoint, a checkpoint of an algorithm with no evaluation policy, or a
missing video encoder or EGL is refused with the reason (exit status 2), without a traceback.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from omegaconf import OmegaConf

from torchrl_atq.recipes.run.checkpoint import CheckpointError
from torchrl_atq.recipes.trained_models import RecipeCheckpoint, load_policy, run_algorithm
from torchrl_atq.recipes.training.evaluation import GymnasiumEvalEnv, VideoError, check_video_support, evaluate

#: a refused input (no checkpoint, an unknown algorithm, no video encoder or EGL): as the recipes' refusals
EXIT_REFUSED = 2


def run_eval_settings(ckpt: RecipeCheckpoint) -> dict:
    """How the checkpoint's recipe evaluates: ``seed`` (of its evaluation at this checkpoint, see the
    module's docstring), ``episodes``, ``num_envs``, ``max_steps`` and ``unit`` (frames or updates).
    Read from the checkpoint's settings and the run's ``config.yaml`` (the evaluation settings, which
    a resumed run may change, are not in the checkpoint)."""
    s = ckpt.settings
    config = ckpt.run_dir / "config.yaml"
    run_eval = OmegaConf.to_container(OmegaConf.load(config)).get("eval", {}) if config.is_file() else {}
    seed = int(s["seed"]) + 10_000
    if s.get("recipe") == "offline":
        seed += ckpt.step  # reseeded at each evaluation by the update count
        rows = [r for r in ckpt.counters.get("evaluations") or [] if r.get("updates") == ckpt.step]
        episodes = rows[-1].get("episodes") if rows else run_eval.get("episodes")
        return {
            "unit": "updates",
            "seed": seed,
            "episodes": int(episodes or 10),
            "num_envs": int(run_eval.get("num_envs", 1)),
            "max_steps": int(run_eval.get("max_steps", 1000)),
        }
    return {
        "unit": "frames",
        "seed": seed,  # a fresh run's evaluation env; a resumed run's was seeded by its first frame count
        "episodes": int(run_eval.get("episodes", 10)),
        "num_envs": int(run_eval.get("num_envs", 1)),
        "max_steps": int(s.get("collector.max_episode_steps") or 1000),
    }


def recorded_evaluation(ckpt: RecipeCheckpoint, unit: str) -> dict | None:
    """The run's own evaluation at the checkpoint's step (the checkpoint's counters), if it made one."""
    rows = [r for r in ckpt.counters.get("evaluations") or [] if r.get(unit) == ckpt.step]
    return rows[-1] if rows else None


def print_table(result: dict) -> None:
    print(f"{'episode':>8} {'return':>14} {'length':>7}")
    for j, (ret, length) in enumerate(zip(result["returns"], result["lengths"], strict=True)):
        print(f"{j:>8} {ret:>14.4f} {length:>7}")
    print(f"{'mean':>8} {result['return']:>14.4f} {result['length']:>7.1f}")
    print(f"{'std':>8} {result['return_std']:>14.4f}")


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(
        description="The deterministic return of a trained run's policy over N episodes, and an mp4 of one.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Defaults: the run's own evaluation settings. The default seed reproduces an offline run's "
        "evaluation at the checkpoint's step and an online run's first evaluation, to the last digit.",
    )
    parser.add_argument("path", help="a run dir (its latest checkpoint), its checkpoints/ or one checkpoints/step_N")
    parser.add_argument("--episodes", type=int, help="episodes to play (default: the run's evaluation's)")
    parser.add_argument("--seed", type=int, help="the env seed (default: the run's evaluation seed at this checkpoint)")
    parser.add_argument("--num-envs", type=int, help="envs stepped side by side (default: the run's eval.num_envs)")
    parser.add_argument("--max-steps", type=int, help="steps per episode at most (default: the run's)")
    parser.add_argument("--video", type=Path, help="write an mp4 of the first episode here")
    parser.add_argument("--video-size", type=int, nargs=2, metavar=("WIDTH", "HEIGHT"), help="frame size (MuJoCo)")
    parser.add_argument("--json", type=Path, help="write the numbers here as JSON")
    parser.add_argument("--device", default="cpu", help="where the policy runs (default: cpu)")
    args = parser.parse_args(argv)
    for name in ("episodes", "num_envs", "max_steps"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.video is not None and args.video.suffix != ".mp4":
        parser.error(f"--video writes an mp4: give a path ending in .mp4, got {str(args.video)!r}")

    try:
        if args.video is not None:
            check_video_support()  # before anything is loaded or played
        # ---------------------------------------------------------------- the run's algorithm gives its policy
        policy, ckpt = load_policy(args.path, device=args.device)
        settings = run_eval_settings(ckpt)
        for name in ("episodes", "seed", "num_envs", "max_steps"):
            if getattr(args, name) is not None:
                settings[name] = getattr(args, name)

        # ---------------------------------------------------------------- the recipes' own evaluation
        torch.set_num_threads(1)  # one small policy call per step: more threads only add overhead
        env = GymnasiumEvalEnv(
            ckpt.env_id,
            seed=settings["seed"],
            device=args.device,
            num_envs=min(settings["num_envs"], settings["episodes"]),
            render_size=tuple(args.video_size) if args.video_size else None,
        )
        try:
            result = evaluate(
                env, policy, num_episodes=settings["episodes"], max_steps=settings["max_steps"], video=args.video
            )
        finally:
            env.close()
    except (CheckpointError, VideoError) as err:
        print(f"evaluate.py: {err}", file=sys.stderr, flush=True)
        raise SystemExit(EXIT_REFUSED) from None

    # ---------------------------------------------------------------- report
    unit = settings["unit"]
    recorded = recorded_evaluation(ckpt, unit)
    algorithm = run_algorithm(ckpt)
    print(
        f"{ckpt.env_id}, {ckpt.settings.get('recipe', 'recipe')} {algorithm}, {ckpt.path} ({ckpt.step} {unit}): "
        f"{settings['episodes']} deterministic episodes, env seed {settings['seed']}, "
        f"{min(settings['num_envs'], settings['episodes'])} env(s) side by side, at most {settings['max_steps']} steps"
    )
    print_table(result)
    if recorded is not None:
        same = all(recorded.get(k) == result[k] for k in ("return", "return_std", "length"))
        print(
            f"the run's own evaluation at {ckpt.step} {unit}: return {recorded['return']:.4f} +- "
            f"{recorded['return_std']:.4f}, length {recorded['length']:.1f}" + (" (reproduced)" if same else "")
        )
    if args.video is not None:
        print(f"video: {args.video} ({result['lengths'][0] + 1} frames, episode 0)")
    out = {
        "checkpoint": str(ckpt.path),
        "step": ckpt.step,
        "unit": unit,
        "env": ckpt.env_id,
        "recipe": ckpt.settings.get("recipe"),
        "algorithm": algorithm,
        **{k: settings[k] for k in ("seed", "episodes", "num_envs", "max_steps")},
        "return": result["return"],
        "return_std": result["return_std"],
        "length": result["length"],
        "returns": result["returns"],
        "lengths": result["lengths"],
        "run_evaluation": recorded,
        "video": None if args.video is None else str(args.video),
    }
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2) + "\n")
    return out


if __name__ == "__main__":
    main()
