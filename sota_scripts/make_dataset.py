"""Make D4RL-format offline datasets on this machine, with no internet.

Modes (``python sota_scripts/make_dataset.py MODE --help`` for all options)::

    # a behaviour policy: train it with the online recipe (SAC), keeping a few checkpoints
    python sota_scripts/atq_sac_online.py env=halfcheetah estimator=sac collector.total_frames=200000 \
        checkpoint.interval_frames=25000 checkpoint.keep=8 hydra.run.dir=data/hc_run

    # D4RL-style datasets (.hdf5 + metadata: env id, policy return, reference returns)
    python sota_scripts/make_dataset.py random --env HalfCheetah-v5 --steps 100000 --out data/hc-random.hdf5
    python sota_scripts/make_dataset.py medium --policy data/hc_run --steps 100000 \
        --out data/hc-medium.hdf5 [--minari-id local/halfcheetah/medium-v0]
    python sota_scripts/make_dataset.py medium-replay --buffer data/hc_run --out data/hc-medium-replay.hdf5

``--policy`` and ``--buffer`` take a checkpoint of the online (or offline) recipe: a run directory
(its latest checkpoint), its ``checkpoints/`` directory or one ``checkpoints/step_N`` (an earlier,
weaker policy: D4RL's "medium" was a policy stopped part-way). The models are rebuilt from the
checkpoint's settings by :func:`torchrl_atq.recipes.trained_models.load_actor`. The rows of each file
are in episode order; ``timeouts`` marks time-limit ends (and the cut at the end of a replay
buffer), ``terminals`` true terminations; ``next_observations`` holds the real next observation
of every row.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_atq.recipes.data.rollouts import (
    collect_episodes,
    complete_returns,
    episodes_to_rows,
    load_buffer_rows,
    rows_to_episodes,
)
from torchrl_atq.recipes.data.scores import NoReferenceScores, normalized_score, reference_scores
from torchrl_atq.recipes.data.writers import write_d4rl_hdf5, write_minari
from torchrl_atq.recipes.run.checkpoint import CheckpointError
from torchrl_atq.recipes.run.resources import NoSpaceError
from torchrl_atq.recipes.run.run_context import exit_on_fault
from torchrl_atq.recipes.run.run_state import EXIT_REFUSED
from torchrl_atq.recipes.trained_models import load_actor, read_recipe_checkpoint


def write_outputs(args, kind: str, env_id: str, rows: dict, episodes: list[dict], extra: dict) -> None:
    try:  # D4RL's reference returns for the env family unless given; none for other envs
        ref_min, ref_max, _ = reference_scores(
            env_id, ref_min_score=args.ref_min_score, ref_max_score=args.ref_max_score
        )
    except NoReferenceScores:
        ref_min = ref_max = None
    returns = complete_returns(episodes)
    policy_return = float(np.mean(returns))
    meta = {
        "env_id": env_id,
        "kind": kind,
        "policy_return": policy_return,
        "episode_return_std": float(np.std(returns)),
        "num_episodes": len(episodes),
        "ref_min_score": ref_min,
        "ref_max_score": ref_max,
        "seed": getattr(args, "seed", None),
        "created_by": "sota_scripts/make_dataset.py",
        "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        **{k: v for k, v in extra.items() if v is not None},
    }
    if ref_min is not None:
        meta["policy_normalized_score"] = float(normalized_score(policy_return, ref_min, ref_max))
    path = write_d4rl_hdf5(args.out, metadata=meta, **rows)
    print(json.dumps({"file": str(path), "rows": int(len(rows["rewards"])), **meta}, default=str), flush=True)
    if args.minari_id:
        write_minari(
            args.minari_id,
            episodes,
            env_id=env_id,
            ref_min_score=ref_min,
            ref_max_score=ref_max,
            algorithm_name=f"make_dataset {kind}",
            description=f"{kind} data made by sota_scripts/make_dataset.py",
            root=args.minari_root,
        )
        print(
            f"Minari dataset {args.minari_id} written (store: {args.minari_root or '$MINARI_DATASETS_PATH'})",
            flush=True,
        )


# ----------------------------------------------------------------------------- modes
def cmd_random(args) -> None:
    import gymnasium as gym

    space = gym.make(args.env).action_space
    space.seed(args.seed)
    episodes = collect_episodes(
        args.env, args.steps, args.seed, lambda obs: np.stack([space.sample() for _ in obs]), args.num_envs
    )
    write_outputs(args, "random", args.env, episodes_to_rows(episodes), episodes, {"policy": "uniform random"})


def cmd_medium(args) -> None:
    torch.set_num_threads(1)  # one rollout at a time: more threads only add overhead
    actor, ckpt = load_actor(args.policy)
    if args.env is not None and args.env != ckpt.env_id:
        raise SystemExit(f"--env {args.env}: the policy {ckpt.path} was trained on {ckpt.env_id}.")
    explore = ExplorationType.DETERMINISTIC if args.deterministic else ExplorationType.RANDOM

    @torch.no_grad()
    def act(obs):
        td = TensorDict({"observation": torch.as_tensor(obs, dtype=torch.float32)}, [obs.shape[0]])
        with set_exploration_type(explore):
            return actor(td)["action"].numpy()

    torch.manual_seed(args.seed)
    episodes = collect_episodes(ckpt.env_id, args.steps, args.seed, act, args.num_envs)
    write_outputs(
        args,
        "medium",
        ckpt.env_id,
        episodes_to_rows(episodes),
        episodes,
        {
            "policy": str(ckpt.path),
            "policy_frames": ckpt.counters.get("frames", ckpt.step),
            "policy_best_eval_return": ckpt.counters.get("best_eval"),
            "action_mode": "deterministic" if args.deterministic else "sampled",
        },
    )


def cmd_medium_replay(args) -> None:
    buffer, env_id, extra = Path(args.buffer), args.env, {"buffer": str(args.buffer)}
    try:  # a recipe run / checkpoint (or its replay_buffer/): the env and the policy's counters from it
        ckpt = read_recipe_checkpoint(buffer.parent if buffer.name == "replay_buffer" else buffer)
    except CheckpointError:
        ckpt = None
    if ckpt is not None:
        if args.env is not None and args.env != ckpt.env_id:
            raise SystemExit(f"--env {args.env}: the buffer of {ckpt.path} was collected on {ckpt.env_id}.")
        workers, envs = _collector_layout(ckpt.run_dir)
        if workers > 1 or envs > 1:
            raise SystemExit(
                f"{ckpt.run_dir} collected with collector.num_workers={workers}, collector.num_envs={envs}: "
                "its replay buffer interleaves the envs' episodes; use a run with one worker and one env."
            )
        buffer, env_id = ckpt.path / "replay_buffer", ckpt.env_id
        extra.update(
            buffer=str(buffer),
            policy_frames=ckpt.counters.get("frames", ckpt.step),
            policy_best_eval_return=ckpt.counters.get("best_eval"),
        )
    if env_id is None:
        raise SystemExit(f"medium-replay needs --env: {args.buffer} is not in a recipe checkpoint.")
    rows = load_buffer_rows(buffer)
    write_outputs(args, "medium-replay", env_id, rows, rows_to_episodes(rows), extra)


def _collector_layout(run_dir: Path) -> tuple[int, int]:
    """``collector.num_workers`` and ``collector.num_envs`` of a run (its ``config.yaml``; 1 when not recorded)."""
    config = run_dir / "config.yaml"
    if not config.is_file():
        return 1, 1
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(config)
    workers, envs = (int(OmegaConf.select(cfg, f"collector.{k}", default=1) or 1) for k in ("num_workers", "num_envs"))
    return workers, envs


def main(argv=None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["train"]:
        raise SystemExit(
            "make_dataset.py train was removed: train the behaviour policy with the online recipe, e.g.\n"
            "  python sota_scripts/atq_sac_online.py env=halfcheetah estimator=sac collector.total_frames=200000 "
            "checkpoint.interval_frames=25000 checkpoint.keep=8 hydra.run.dir=data/hc_run\n"
            "then: make_dataset.py medium --policy data/hc_run (or one of its checkpoints/step_N) ..."
        )
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="mode", required=True)

    def common(p, env_required=True):
        p.add_argument("--env", required=env_required, default=None, help="Gymnasium id, e.g. HalfCheetah-v5")
        p.add_argument("--out", required=True, help="output .hdf5 file")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument(
            "--ref-min-score",
            type=float,
            default=None,
            help="reference return of a random policy (default: D4RL's for the env family)",
        )
        p.add_argument("--ref-max-score", type=float, default=None, help="reference expert return (default: D4RL's)")
        p.add_argument("--minari-id", default=None, help="also write a local Minari dataset with this id")
        p.add_argument("--minari-root", default=None, help="Minari store (default $MINARI_DATASETS_PATH)")
        p.add_argument(
            "--num-envs",
            type=int,
            default=10,
            help="envs stepped side by side, one batched policy call per step (random, medium)",
        )

    def mode(name, help, func, env_required=False):
        p = sub.add_parser(name, help=help)
        common(p, env_required=env_required)
        p.set_defaults(func=func)
        return p

    mode("random", "uniform random actions", cmd_random, env_required=True).add_argument(
        "--steps", type=int, default=100_000
    )
    medium = mode("medium", "rollouts of a policy checkpoint", cmd_medium)
    medium.add_argument(
        "--policy",
        required=True,
        help="a run of sota_scripts/atq_sac_online.py (its latest checkpoint) or one checkpoints/step_N",
    )
    medium.add_argument("--steps", type=int, default=100_000)
    medium.add_argument("--deterministic", action="store_true", help="tanh(loc) actions instead of sampled ones")
    mode("medium-replay", "a run's replay buffer", cmd_medium_replay).add_argument(
        "--buffer",
        required=True,
        help="a recipe run / checkpoint (its replay_buffer/), or a TensorDict memmap directory (with --env)",
    )

    args = parser.parse_args(argv)
    if getattr(args, "steps", 1) < 1:
        parser.error("--steps must be >= 1")
    try:
        args.func(args)
    except NoSpaceError as err:  # the message and exit status 74, no traceback; nothing half-written is left
        print(f"make_dataset.py: {err}", file=sys.stderr, flush=True)
        raise SystemExit(err.exit_status) from None


def cli(argv=None) -> None:
    """:func:`main` as a command: a refused policy, buffer, dataset or argument prints its message without
    a traceback and exits with status 2 (:data:`~torchrl_atq.recipes.run.run_state.EXIT_REFUSED`, argparse's
    own; ``HYDRA_FULL_ERROR=1`` prints the traceback too); a full disk exits with 74."""
    with exit_on_fault():  # CheckpointError, DatasetError: "Refused: <message>", status 2
        try:
            main(argv)
        except SystemExit as stop:
            if not isinstance(stop.code, str):
                raise
            print(f"Refused: {stop.code}", file=sys.stderr, flush=True)  # the refusals worded here
            raise SystemExit(EXIT_REFUSED) from None


if __name__ == "__main__":
    cli()
