"""Make D4RL-format offline datasets on this machine, with no internet.

Modes (``python sota_scripts/make_dataset.py MODE --help`` for all options)::

    # a behaviour policy when no online-recipe checkpoint is at hand: a short online SAC run that
    # stops once a deterministic evaluation reaches --stop-return (D4RL "medium": a policy stopped
    # part-way), keeping policy snapshots and the run's replay buffer
    python sota_scripts/make_dataset.py train --env HalfCheetah-v5 --stop-return 3000 --out data/hc_run

    # D4RL-style datasets (.hdf5 + metadata: env id, policy return, reference returns)
    python sota_scripts/make_dataset.py random --env HalfCheetah-v5 --steps 100000 --out data/hc-random.hdf5
    python sota_scripts/make_dataset.py medium --policy data/hc_run/policy.pt --steps 100000 \
        --out data/hc-medium.hdf5 [--minari-id local/halfcheetah/medium-v0]
    python sota_scripts/make_dataset.py medium-replay --buffer data/hc_run/replay --env HalfCheetah-v5 \
        --out data/hc-medium-replay.hdf5

``--policy`` accepts this script's snapshots (``train``) and checkpoints of the online recipe
(``sota_scripts/atq_sac_online.py``) or the offline one: any ``torch.save``'d dict holding the actor's
``state_dict`` (see :func:`load_policy`). The rows of each file are in episode order; ``timeouts``
marks time-limit ends (and the cut at the end of a replay buffer), ``terminals`` true terminations;
``next_observations`` holds the real next observation of every row.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402

from torchrl_atq.recipes.scores import D4RL_REF_SCORES, env_family, normalized_score  # noqa: E402
from torchrl_atq.recipes.writers import write_d4rl_hdf5, write_minari  # noqa: E402

POLICY_FORMAT = "torchrl_atq.policy/1"


# ----------------------------------------------------------------------------- helpers
def reference_for(env_id: str, ref_min: float | None, ref_max: float | None) -> tuple[float | None, float | None]:
    """D4RL reference returns for the env's family unless given."""
    if ref_min is not None and ref_max is not None:
        return float(ref_min), float(ref_max)
    family = env_family(env_id)
    if family in D4RL_REF_SCORES:
        return D4RL_REF_SCORES[family]
    return None, None


def build_actor(env_id: str, model: dict):
    from torchrl_atq.recipes.envs import env_specs, make_env
    from torchrl_atq.recipes.models import make_sac_models

    env = make_env(env_id)
    specs = env_specs(env)
    env.close()
    actor, _ = make_sac_models(specs["obs_dim"], specs["action_spec"], num_cells=int(model.get("num_cells", 256)),
                               depth=int(model.get("depth", 2)), activation=model.get("activation", "relu"))
    return actor


def _find_actor_state(obj, path: str):
    """The actor's state dict inside a snapshot (``actor``) or a recipe checkpoint's ``state.pt``
    (``loss`` -> ``actor_network_params.*``, the loss's copy of the actor's parameters)."""
    if not isinstance(obj, dict):
        raise ValueError(f"{path}: not a checkpoint dict (got {type(obj).__name__}).")
    if isinstance(obj.get("actor"), dict):
        return obj["actor"]
    loss = obj.get("loss")
    if isinstance(loss, dict):
        prefix = "actor_network_params."
        actor = {k[len(prefix):]: v for k, v in loss.items() if k.startswith(prefix)}
        if actor:
            return actor
    raise ValueError(
        f"{path}: no actor state found (keys {sorted(obj)}); expected a snapshot of make_dataset.py train "
        "(an 'actor' entry) or a recipe checkpoint (a 'loss' entry with actor_network_params)."
    )


def load_policy(path: str | Path, env_id: str | None = None):
    """``(actor, info)`` from a policy snapshot of ``train`` or a checkpoint of the online / offline
    recipe (a checkpoint directory, a run's ``checkpoints/`` directory or a run directory).

    ``info`` has ``env_id``, ``model`` (num_cells, depth, activation) and ``eval_return`` when known.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"Policy checkpoint not found: {path}")
    model: dict = {}
    info: dict = {}
    if path.is_dir():  # a recipe checkpoint: state.pt + manifest.json (torchrl_atq.recipes.checkpoint)
        from torchrl_atq.recipes.checkpoint import find_checkpoint, read_manifest

        manifest = read_manifest(find_checkpoint(path))
        meta = manifest.get("metadata", {})
        obj = torch.load(Path(manifest["path"]) / "state.pt", map_location="cpu", weights_only=True)
        model = {k: meta[f"network.{k}"] for k in ("num_cells", "depth", "activation") if f"network.{k}" in meta}
        env_id = env_id or meta.get("env.name") or meta.get("env")
        counters = obj.get("counters", {})
        info = {"frames": counters.get("frames", manifest.get("step")), "eval_return": counters.get("best_eval")}
        source = str(manifest["path"])
    else:
        obj = torch.load(path, map_location="cpu", weights_only=False)
        if isinstance(obj, dict):
            model = dict(obj.get("model") or {})
            env_id = env_id or obj.get("env_id")
            info = {"frames": obj.get("frames"), "eval_return": obj.get("eval_return")}
        source = str(path)
    state = _find_actor_state(obj, source)
    if env_id is None:
        raise ValueError(f"{source}: the checkpoint does not say its env; pass --env.")
    actor = build_actor(env_id, model)
    try:
        actor.load_state_dict(state)
    except RuntimeError as err:
        raise ValueError(f"{source}: the actor weights do not fit a {model or 'default'} actor for {env_id}: {err}") from err
    return actor, {"env_id": env_id, "model": model, **info}


def collect_episodes(env_id: str, steps: int, seed: int, act_fn, num_envs: int = 1) -> list[dict]:
    """Roll out ``act_fn(obs [K, obs_dim]) -> actions [K, act_dim]`` in ``num_envs`` Gymnasium envs
    (env ``i`` reset with ``seed + i``) for ``steps`` steps in total.

    The policy is called once per step on the batch of all envs (much cheaper per step than one
    call per env). Episodes end on termination or the env's time limit and are returned whole, in
    the order they finished; the episodes still running when ``steps`` is reached come last,
    their final step marked truncated and ``"cut": True``.
    """
    import gymnasium as gym

    num_envs = max(1, min(int(num_envs), int(steps)))
    envs = [gym.make(env_id) for _ in range(num_envs)]

    def new_episode(first_obs):
        return {"observations": [first_obs], "actions": [], "rewards": [], "terminations": [], "truncations": []}

    def close(ep, cut):
        out = {k: np.asarray(v) for k, v in ep.items()}
        out["cut"] = cut
        return out

    obs = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    for i, env in enumerate(envs):
        env.action_space.seed(seed + i)
    current = [new_episode(o) for o in obs]
    episodes: list[dict] = []
    taken = 0
    while taken < steps:
        active = list(range(min(num_envs, steps - taken)))
        actions = np.asarray(act_fn(np.stack([obs[i] for i in active])), dtype=np.float32)
        for j, i in enumerate(active):
            next_obs, reward, terminated, truncated, _ = envs[i].step(actions[j])
            ep = current[i]
            ep["observations"].append(next_obs)
            ep["actions"].append(actions[j])
            ep["rewards"].append(float(reward))
            ep["terminations"].append(bool(terminated))
            ep["truncations"].append(bool(truncated))
            taken += 1
            if terminated or truncated:
                episodes.append(close(ep, cut=False))
                obs[i] = envs[i].reset()[0]
                current[i] = new_episode(obs[i])
            else:
                obs[i] = next_obs
    for ep in current:
        if ep["actions"]:
            ep["truncations"][-1] = True
            episodes.append(close(ep, cut=True))
    for env in envs:
        env.close()
    return episodes


def episodes_to_rows(episodes: list[dict]) -> dict[str, np.ndarray]:
    """D4RL rows (observations, actions, rewards, terminals, timeouts, next_observations)."""
    return {
        "observations": np.concatenate([e["observations"][:-1] for e in episodes]),
        "next_observations": np.concatenate([e["observations"][1:] for e in episodes]),
        "actions": np.concatenate([e["actions"] for e in episodes]),
        "rewards": np.concatenate([e["rewards"] for e in episodes]),
        "terminals": np.concatenate([e["terminations"] for e in episodes]),
        "timeouts": np.concatenate([e["truncations"] & ~e["terminations"] for e in episodes]),
    }


def rows_to_episodes(rows: dict[str, np.ndarray]) -> list[dict]:
    """Inverse of :func:`episodes_to_rows` (needs ``next_observations``)."""
    ends = np.nonzero(rows["terminals"] | rows["timeouts"])[0]
    if len(ends) == 0 or ends[-1] != len(rows["rewards"]) - 1:
        ends = np.r_[ends, len(rows["rewards"]) - 1]
    episodes, start = [], 0
    for end in ends:
        sl = slice(start, end + 1)
        episodes.append({
            "observations": np.concatenate([rows["observations"][sl], rows["next_observations"][end:end + 1]]),
            "actions": rows["actions"][sl],
            "rewards": rows["rewards"][sl],
            "terminations": rows["terminals"][sl].astype(bool),
            "truncations": (rows["timeouts"][sl] | (np.arange(start, end + 1) == end) & ~rows["terminals"][sl]).astype(bool),
        })
        start = end + 1
    return episodes


def complete_returns(episodes: list[dict]) -> list[float]:
    """Returns of the episodes that ended by termination or the time limit (not those cut at the
    end of the collection; if every episode was cut, of those)."""
    out = [float(np.sum(e["rewards"])) for e in episodes if not e.get("cut", False)]
    return out or [float(np.sum(e["rewards"])) for e in episodes]


def write_outputs(args, kind: str, env_id: str, rows: dict, episodes: list[dict], extra: dict) -> None:
    ref_min, ref_max = reference_for(env_id, args.ref_min_score, args.ref_max_score)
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
        write_minari(args.minari_id, episodes, env_id=env_id, ref_min_score=ref_min, ref_max_score=ref_max,
                     algorithm_name=f"make_dataset {kind}", description=f"{kind} data made by sota_scripts/make_dataset.py",
                     root=args.minari_root)
        print(f"Minari dataset {args.minari_id} written (store: {args.minari_root or '$MINARI_DATASETS_PATH'})",
              flush=True)


# ----------------------------------------------------------------------------- modes
def cmd_random(args) -> None:
    import gymnasium as gym

    space = gym.make(args.env).action_space
    space.seed(args.seed)
    episodes = collect_episodes(args.env, args.steps, args.seed,
                                lambda obs: np.stack([space.sample() for _ in obs]), args.num_envs)
    write_outputs(args, "random", args.env, episodes_to_rows(episodes), episodes, {"policy": "uniform random"})


def cmd_medium(args) -> None:
    torch.set_num_threads(1)  # one rollout at a time: more threads only add overhead
    actor, info = load_policy(args.policy, args.env)
    env_id = info["env_id"]
    explore = ExplorationType.DETERMINISTIC if args.deterministic else ExplorationType.RANDOM

    @torch.no_grad()
    def act(obs):
        td = TensorDict({"observation": torch.as_tensor(obs, dtype=torch.float32)}, [obs.shape[0]])
        with set_exploration_type(explore):
            return actor(td)["action"].numpy()

    torch.manual_seed(args.seed)
    episodes = collect_episodes(env_id, args.steps, args.seed, act, args.num_envs)
    write_outputs(args, "medium", env_id, episodes_to_rows(episodes), episodes,
                  {"policy": str(args.policy), "policy_eval_return": info.get("eval_return"),
                   "policy_frames": info.get("frames"),
                   "action_mode": "deterministic" if args.deterministic else "sampled"})


def load_buffer_rows(path: str | Path) -> dict[str, np.ndarray]:
    """Rows of a saved replay buffer: a TensorDict memmap directory (``train``'s ``replay``), a
    ``ReplayBuffer.dumps`` directory (a recipe checkpoint's ``replay_buffer/``; filled part only,
    unrolled if the ring buffer wrapped) or a ``.pt`` file holding a TensorDict, in TorchRL's layout
    (``observation``, ``action``, ``("next", ...)``), in collection order. One environment only:
    rows from several collector workers would interleave episodes."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"Replay buffer not found: {path}")
    if path.is_file():
        td = torch.load(path, map_location="cpu", weights_only=False)
    elif (path / "storage" / "storage_metadata.json").is_file():
        # ReplayBuffer.dumps (e.g. a checkpoint's replay_buffer/): the storage has the buffer's
        # capacity; keep its filled length, oldest first when the ring buffer has wrapped
        length = int(json.loads((path / "storage" / "storage_metadata.json").read_text())["len"])
        td = TensorDict.load_memmap(path / "storage").reshape(-1)
        capacity = td.shape[0]
        td = td[:length]
        writer = path / "writer" / "metadata.json"
        if length == capacity and writer.is_file():
            cursor = int(json.loads(writer.read_text()).get("cursor", 0)) % capacity
            if cursor:
                td = torch.cat([td[cursor:], td[:cursor]], 0)
    else:
        td = TensorDict.load_memmap(path)
    if not isinstance(td, TensorDict) and hasattr(td, "to_tensordict"):
        td = td.to_tensordict()
    td = td.reshape(-1)
    for key in ("observation", "action", ("next", "observation"), ("next", "reward"), ("next", "terminated")):
        if key not in td.keys(True):
            raise ValueError(f"{path}: replay buffer has no field {key!r} (fields {sorted(map(str, td.keys(True, True)))}).")
    term = td["next", "terminated"].reshape(-1).numpy().astype(bool)
    if ("next", "truncated") in td.keys(True):
        trunc = td["next", "truncated"].reshape(-1).numpy().astype(bool)
    else:
        trunc = td["next", "done"].reshape(-1).numpy().astype(bool) & ~term
    trunc = trunc & ~term
    trunc[-1] = trunc[-1] or not term[-1]  # the buffer ends part-way through an episode
    return {
        "observations": td["observation"].numpy(),
        "next_observations": td["next", "observation"].numpy(),
        "actions": td["action"].numpy(),
        "rewards": td["next", "reward"].reshape(-1).numpy(),
        "terminals": term,
        "timeouts": trunc,
    }


def cmd_medium_replay(args) -> None:
    rows = load_buffer_rows(args.buffer)
    env_id = args.env
    meta_file = Path(args.buffer).parent / "run.json"
    extra = {"buffer": str(args.buffer)}
    if meta_file.is_file():
        run = json.loads(meta_file.read_text())
        env_id = env_id or run.get("env_id")
        extra.update(policy_eval_return=run.get("final_eval_return"), policy_frames=run.get("frames"))
    if env_id is None:
        raise SystemExit("medium-replay needs --env (no run.json next to the buffer).")
    write_outputs(args, "medium-replay", env_id, rows, rows_to_episodes(rows), extra)


def cmd_train(args) -> None:
    """A short online SAC run (the library's ATQSACLoss with estimator='sac', TorchRL Collector)."""
    from torch.optim import Adam
    from torchrl.collectors import Collector
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.objectives import SoftUpdate

    from torchrl_atq.recipes.envs import env_specs, make_env
    from torchrl_atq.recipes.evaluation import evaluate
    from torchrl_atq.recipes.models import make_atq_loss, make_sac_models

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    np.random.seed(args.seed)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = make_env(args.env, seed=args.seed)
    eval_env = make_env(args.env, seed=args.seed + 1000)
    specs = env_specs(env)
    model = {"num_cells": args.num_cells, "depth": args.depth, "activation": "relu"}
    actor, qvalue = make_sac_models(specs["obs_dim"], specs["action_spec"], **model)
    loss = make_atq_loss(actor, qvalue, estimator="sac", num_qvalue_nets=2, seed=args.seed)
    updater = SoftUpdate(loss, tau=0.005)
    optim = Adam(loss.parameters(), lr=3e-4)
    collector = Collector(env, actor, frames_per_batch=args.frames_per_batch, total_frames=args.max_frames,
                          init_random_frames=args.init_random_frames)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(args.max_frames), batch_size=256)
    t0 = time.time()
    frames, updates, next_eval, last_eval = 0, 0, args.eval_every, None
    stop_reason = "max_frames"

    def snapshot(name: str, eval_return):
        torch.save({"format": POLICY_FORMAT, "env_id": args.env, "model": model, "actor": actor.state_dict(),
                    "eval_return": eval_return, "frames": frames, "updates": updates}, out / name)

    for batch in collector:
        batch = batch.reshape(-1)
        rb.extend(batch)
        frames += batch.numel()
        if frames >= args.init_random_frames:
            for _ in range(batch.numel()):
                td = rb.sample()
                losses = loss(td)
                total = losses["loss_actor"] + losses["loss_qvalue"] + losses["loss_alpha"]
                optim.zero_grad()
                total.backward()
                optim.step()
                updater.step()
                updates += 1
            collector.update_policy_weights_()
        if frames >= next_eval:
            next_eval += args.eval_every
            last_eval = evaluate(eval_env, actor, num_episodes=args.eval_episodes, max_steps=1000)["return"]
            snapshot(f"policy_{frames:07d}.pt", last_eval)
            print(f"frames {frames} updates {updates} eval_return {last_eval:.1f} "
                  f"elapsed {time.time() - t0:.0f}s", flush=True)
            if args.stop_return is not None and last_eval >= args.stop_return:
                stop_reason = f"eval return {last_eval:.1f} >= {args.stop_return}"
                break
        if args.max_minutes and time.time() - t0 > 60 * args.max_minutes:
            stop_reason = f"time limit {args.max_minutes} min"
            break
    collector.shutdown()
    if last_eval is None or frames % args.eval_every:
        last_eval = evaluate(eval_env, actor, num_episodes=args.eval_episodes, max_steps=1000)["return"]
    snapshot("policy.pt", last_eval)
    rb[: len(rb)].memmap(out / "replay")
    run = {"env_id": args.env, "frames": frames, "updates": updates, "final_eval_return": last_eval,
           "stop_reason": stop_reason, "wall_s": round(time.time() - t0, 1), "seed": args.seed, "model": model}
    (out / "run.json").write_text(json.dumps(run, indent=1))
    print(json.dumps(run), flush=True)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="mode", required=True)

    def common(p, env_required=True):
        p.add_argument("--env", required=env_required, default=None, help="Gymnasium id, e.g. HalfCheetah-v5")
        p.add_argument("--out", required=True, help="output .hdf5 file")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--ref-min-score", type=float, default=None,
                       help="reference return of a random policy (default: D4RL's for the env family)")
        p.add_argument("--ref-max-score", type=float, default=None, help="reference expert return (default: D4RL's)")
        p.add_argument("--minari-id", default=None, help="also write a local Minari dataset with this id")
        p.add_argument("--minari-root", default=None, help="Minari store (default $MINARI_DATASETS_PATH)")
        p.add_argument("--num-envs", type=int, default=10,
                       help="envs stepped side by side, one batched policy call per step (random, medium)")

    p = sub.add_parser("random", help="uniform random actions")
    common(p)
    p.add_argument("--steps", type=int, default=100_000)
    p.set_defaults(func=cmd_random)

    p = sub.add_parser("medium", help="rollouts of a policy checkpoint")
    common(p, env_required=False)
    p.add_argument("--policy", required=True)
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--deterministic", action="store_true", help="tanh(loc) actions instead of sampled ones")
    p.set_defaults(func=cmd_medium)

    p = sub.add_parser("medium-replay", help="a run's replay buffer")
    common(p, env_required=False)
    p.add_argument("--buffer", required=True)
    p.set_defaults(func=cmd_medium_replay)

    p = sub.add_parser("train", help="short online SAC run for a behaviour policy (+ its replay buffer)")
    p.add_argument("--env", required=True)
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-frames", type=int, default=100_000)
    p.add_argument("--max-minutes", type=float, default=None)
    p.add_argument("--stop-return", type=float, default=None)
    p.add_argument("--init-random-frames", type=int, default=5000)
    p.add_argument("--frames-per-batch", type=int, default=500)
    p.add_argument("--eval-every", type=int, default=5000)
    p.add_argument("--eval-episodes", type=int, default=1)
    p.add_argument("--num-cells", type=int, default=256)
    p.add_argument("--depth", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    p.set_defaults(func=cmd_train)

    args = parser.parse_args(argv)
    for name in ("steps", "max_frames"):
        if getattr(args, name, 1) is not None and getattr(args, name, 1) < 1:
            parser.error(f"--{name.replace('_', '-')} must be >= 1")
    args.func(args)


if __name__ == "__main__":
    main()
