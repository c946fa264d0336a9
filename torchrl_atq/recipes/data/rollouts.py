"""Transitions for offline datasets made on this machine: rollouts of a policy in Gymnasium envs and
the rows of a saved replay buffer, in D4RL's layout (what ``sota_scripts/make_dataset.py`` writes).

* :func:`collect_episodes`: ``num_envs`` envs stepped side by side under one batched policy call;
* :func:`episodes_to_rows` / :func:`rows_to_episodes`: D4RL's flat arrays (``observations``,
  ``actions``, ``rewards``, ``terminals``, ``timeouts``, ``next_observations``) and back;
* :func:`complete_returns`: the returns of the episodes that ended;
* :func:`load_buffer_rows`: a recipe checkpoint's ``replay_buffer/`` (or a TensorDict memmap) as rows.

Examples:
    >>> import numpy as np
    >>> episodes = collect_episodes("Pendulum-v1", steps=250, seed=0, act_fn=lambda obs: np.zeros((len(obs), 1)))
    >>> rows = episodes_to_rows(episodes)
    >>> len(rows["rewards"]), int(rows["timeouts"].sum()), len(rows_to_episodes(rows))
    (250, 2, 2)
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

__all__ = ["collect_episodes", "complete_returns", "episodes_to_rows", "load_buffer_rows", "rows_to_episodes"]


def collect_episodes(env_id: str, steps: int, seed: int, act_fn, num_envs: int = 1) -> list[dict]:
    """Roll out ``act_fn(obs [K, obs_dim]) -> actions [K, act_dim]`` in ``num_envs`` Gymnasium envs
    (env ``i`` reset with ``seed + i``) for ``steps`` steps in total.

    The policy is called once per step on the batch of all envs (much cheaper per step than one
    call per env). Episodes end on termination or the env's time limit and are returned whole, in
    the order they finished; the episodes still running when ``steps`` is reached come last,
    their final step marked truncated and ``"cut": True``. Actions are clipped to the action space
    (stored as the env executed them).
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
        actions = np.clip(actions, envs[0].action_space.low, envs[0].action_space.high)  # what the env executes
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
        episodes.append(
            {
                "observations": np.concatenate([rows["observations"][sl], rows["next_observations"][end : end + 1]]),
                "actions": rows["actions"][sl],
                "rewards": rows["rewards"][sl],
                "terminations": rows["terminals"][sl].astype(bool),
                "truncations": (
                    rows["timeouts"][sl] | (np.arange(start, end + 1) == end) & ~rows["terminals"][sl]
                ).astype(bool),
            }
        )
        start = end + 1
    return episodes


def complete_returns(episodes: list[dict]) -> list[float]:
    """Returns of the episodes that ended by termination or the time limit (not those cut at the
    end of the collection; if every episode was cut, of those)."""
    out = [float(np.sum(e["rewards"])) for e in episodes if not e.get("cut", False)]
    return out or [float(np.sum(e["rewards"])) for e in episodes]


def load_buffer_rows(path: str | Path) -> dict[str, np.ndarray]:
    """Rows of a saved replay buffer: a ``ReplayBuffer.dumps`` directory (a recipe checkpoint's
    ``replay_buffer/``; filled part only, unrolled if the ring buffer wrapped) or a TensorDict
    memmap directory (``TensorDict.memmap``), in TorchRL's layout (``observation``, ``action``,
    ``("next", ...)``), in collection order. One environment only: rows from several collector
    workers would interleave episodes."""
    path = Path(path)
    if not path.is_dir():
        raise FileNotFoundError(
            f"Replay buffer not found: {path} (expected a directory: a recipe run, a "
            "checkpoint's replay_buffer/ or a TensorDict memmap)."
        )
    if (path / "storage" / "storage_metadata.json").is_file():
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
            raise ValueError(
                f"{path}: replay buffer has no field {key!r} (fields {sorted(map(str, td.keys(True, True)))})."
            )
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
