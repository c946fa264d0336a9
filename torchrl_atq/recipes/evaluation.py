"""Deterministic evaluation rollouts.

:func:`evaluate` runs them in a TorchRL env (``env.rollout``) or, faster, in a
:class:`GymnasiumEvalEnv`: the Gymnasium env stepped directly and the TorchRL policy called on a
one-entry TensorDict per step, with no TorchRL env, transforms or rollout stacking in between (on the
2-core AMD EPYC: 0.69 instead of 1.65 ms per HalfCheetah step with a 64x64 actor). Both give the same
returns for the same seed: the Gymnasium env is seeded and reset as TorchRL's ``GymEnv`` does it
(``set_seed(s)`` resets with ``seed=s``, every episode then resets unseeded), observations are cast to
float32 as ``DoubleToFloat`` does, and the rewards are summed as the rollout's float32 column.

Examples:
    >>> import torch
    >>> from torchrl_atq.recipes.envs import make_env, env_specs
    >>> from torchrl_atq.recipes.models import make_sac_models
    >>> env = make_env("InvertedPendulum-v5", seed=0)
    >>> s = env_specs(env)
    >>> actor, _ = make_sac_models(s["obs_dim"], s["action_spec"], num_cells=8, depth=1)
    >>> out = evaluate(env, actor, num_episodes=2, max_steps=50)
    >>> sorted(out), len(out["returns"])
    (['length', 'return', 'return_std', 'returns'], 2)
    >>> env.close()
    >>> fast = GymnasiumEvalEnv("InvertedPendulum-v5", seed=0)
    >>> evaluate(fast, actor, num_episodes=2, max_steps=50)["returns"] == out["returns"]
    True
    >>> fast.close()
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from .envs import check_num_envs

__all__ = ["GymnasiumEvalEnv", "evaluate"]


class GymnasiumEvalEnv:
    """A Gymnasium env for :func:`evaluate`'s deterministic rollouts, without TorchRL's env machinery.

    Args:
        name: a Gymnasium id, e.g. ``"HalfCheetah-v5"``.
        seed: if given, :meth:`set_seed` at construction (as ``make_env(name, seed=...)``).
        max_episode_steps: truncation length (as ``StepCounter(max_steps=...)``); ``None`` keeps
            Gymnasium's TimeLimit.
        device: where the policy's observations are put (its parameters' device).
        observation_key, action_key: the policy's input and output keys.
        num_envs: how many copies of the env :func:`evaluate` steps side by side, with one policy call
            on all of them per step. 1 (the default) gives a TorchRL rollout's returns bit for bit;
            ``k > 1`` runs episode ``j`` in copy ``j % k``, copy ``i`` seeded with ``seed + i`` (copy 0
            plays the same first episode as ``num_envs=1``). Another draw of initial states, the same
            deterministic policy: the mean return estimates the same quantity.

    Examples:
        >>> env = GymnasiumEvalEnv("HalfCheetah-v5", seed=3, max_episode_steps=10)
        >>> env.env.spec.id, env.max_episode_steps
        ('HalfCheetah-v5', 10)
        >>> env.close()
        >>> batched = GymnasiumEvalEnv("HalfCheetah-v5", seed=3, max_episode_steps=10, num_envs=4)
        >>> len(batched.envs), batched.env is batched.envs[0]
        (4, True)
        >>> batched.close()
    """

    def __init__(
        self,
        name: str,
        *,
        seed: int | None = None,
        max_episode_steps: int | None = None,
        device: torch.device | str = "cpu",
        observation_key: str = "observation",
        action_key: str = "action",
        num_envs: int = 1,
    ) -> None:
        import gymnasium as gym

        check_num_envs(num_envs)
        self.envs = [gym.make(name) for _ in range(num_envs)]
        self.env = self.envs[0]
        self.max_episode_steps = max_episode_steps
        self.device = torch.device(device)
        self.observation_key, self.action_key = observation_key, action_key
        if seed is not None:
            self.set_seed(seed)

    @property
    def num_envs(self) -> int:
        return len(self.envs)

    def set_seed(self, seed: int) -> None:
        """Seed the env as TorchRL's ``GymEnv.set_seed`` does: one reset with ``seed`` (copy ``i`` with
        ``seed + i``)."""
        for i, env in enumerate(self.envs):
            env.reset(seed=int(seed) + i)

    def _limit(self, max_steps: int) -> int:
        return max_steps if self.max_episode_steps is None else min(max_steps, self.max_episode_steps)

    def episode(self, policy, max_steps: int) -> tuple[float, int]:
        """One episode of ``policy`` in the first copy (call it in the exploration mode wanted):
        ``(return, length)``."""
        limit = self._limit(max_steps)
        obs, _ = self.env.reset()
        rewards = []
        for _ in range(limit):
            td = TensorDict({self.observation_key: torch.as_tensor(obs, dtype=torch.float32, device=self.device)})
            action = policy(td).get(self.action_key)
            obs, reward, terminated, truncated, _ = self.env.step(action.cpu().numpy())
            rewards.append(reward)
            if terminated or truncated:
                break
        return _float32_return(rewards), len(rewards)

    def episodes(self, policy, num_episodes: int, max_steps: int) -> list[tuple[float, int]]:
        """``num_episodes`` episodes, ``(return, length)`` each in episode order: one after another in
        the single env, or side by side in the copies, one batched policy call per step."""
        if self.num_envs == 1:
            return [self.episode(policy, max_steps) for _ in range(num_episodes)]
        limit = self._limit(max_steps)
        owed = [len(range(i, num_episodes, self.num_envs)) for i in range(self.num_envs)]  # episodes per copy
        order = [[] for _ in self.envs]  # each copy's finished episodes
        obs, rewards, active = {}, {}, []
        for i, env in enumerate(self.envs):
            if owed[i]:
                obs[i], rewards[i] = env.reset()[0], []
                active.append(i)
        while active:
            batch = torch.as_tensor(np.stack([obs[i] for i in active]), dtype=torch.float32, device=self.device)
            td = TensorDict({self.observation_key: batch}, batch_size=[len(active)])
            actions = policy(td).get(self.action_key).cpu().numpy()
            still = []
            for row, i in enumerate(active):
                obs[i], reward, terminated, truncated, _ = self.envs[i].step(actions[row])
                rewards[i].append(reward)
                if terminated or truncated or len(rewards[i]) >= limit:
                    order[i].append((_float32_return(rewards[i]), len(rewards[i])))
                    owed[i] -= 1
                    if owed[i]:
                        obs[i], rewards[i] = self.envs[i].reset()[0], []
                    else:
                        continue
                still.append(i)
            active = still
        return [order[j % self.num_envs][j // self.num_envs] for j in range(num_episodes)]

    def close(self) -> None:
        for env in self.envs:
            env.close()


def _float32_return(rewards) -> float:
    """The sum of an episode's rewards as TorchRL's rollout column [T, 1] of float32 rewards sums it."""
    return float(torch.tensor(rewards, dtype=torch.float32).unsqueeze(-1).sum())


@torch.no_grad()
def evaluate(env, policy, *, num_episodes: int = 10, max_steps: int = 1000) -> dict:
    """Run ``num_episodes`` episodes of ``policy`` with ``ExplorationType.DETERMINISTIC`` in ``env``, a
    TorchRL env or a :class:`GymnasiumEvalEnv`.

    For a TanhNormal actor that is ``tanh(loc)`` rescaled to the action bounds (TanhNormal has no
    ``mean``). Each episode stops at termination/truncation or after ``max_steps`` steps.

    Returns:
        ``{"return": mean return, "return_std", "length": mean episode length,
        "returns": list of the episodes' returns}``.
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes must be >= 1, got {num_episodes}.")
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        if isinstance(env, GymnasiumEvalEnv):
            episodes = env.episodes(policy, num_episodes, max_steps)
        else:
            episodes = []
            for _ in range(num_episodes):
                td = env.rollout(max_steps, policy, auto_reset=True, break_when_any_done=True, auto_cast_to_device=True)
                episodes.append((float(td["next", "reward"].sum()), int(td.shape[-1])))
    returns, lengths = [ret for ret, _ in episodes], [length for _, length in episodes]
    mean = sum(returns) / len(returns)
    std = math.sqrt(sum((r - mean) ** 2 for r in returns) / len(returns))
    return {"return": mean, "return_std": std, "length": sum(lengths) / len(lengths), "returns": returns}
