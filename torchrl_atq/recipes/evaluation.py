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

import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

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

    Examples:
        >>> env = GymnasiumEvalEnv("HalfCheetah-v5", seed=3, max_episode_steps=10)
        >>> env.env.spec.id, env.max_episode_steps
        ('HalfCheetah-v5', 10)
        >>> env.close()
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
    ) -> None:
        import gymnasium as gym

        self.env = gym.make(name)
        self.max_episode_steps = max_episode_steps
        self.device = torch.device(device)
        self.observation_key, self.action_key = observation_key, action_key
        if seed is not None:
            self.set_seed(seed)

    def set_seed(self, seed: int) -> None:
        """Seed the env as TorchRL's ``GymEnv.set_seed`` does: one reset with ``seed``."""
        self.env.reset(seed=int(seed))

    def episode(self, policy, max_steps: int) -> tuple[float, int]:
        """One episode of ``policy`` (call it in the exploration mode wanted): ``(return, length)``."""
        limit = max_steps if self.max_episode_steps is None else min(max_steps, self.max_episode_steps)
        obs, _ = self.env.reset()
        rewards = []
        for _ in range(limit):
            td = TensorDict({self.observation_key: torch.as_tensor(obs, dtype=torch.float32, device=self.device)})
            action = policy(td).get(self.action_key)
            obs, reward, terminated, truncated, _ = self.env.step(action.cpu().numpy())
            rewards.append(reward)
            if terminated or truncated:
                break
        # summed as TorchRL's rollout column [T, 1] of float32 rewards
        return float(torch.tensor(rewards, dtype=torch.float32).unsqueeze(-1).sum()), len(rewards)

    def close(self) -> None:
        self.env.close()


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
    returns, lengths = [], []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(num_episodes):
            if isinstance(env, GymnasiumEvalEnv):
                ret, length = env.episode(policy, max_steps)
            else:
                td = env.rollout(max_steps, policy, auto_reset=True, break_when_any_done=True, auto_cast_to_device=True)
                ret, length = float(td["next", "reward"].sum()), int(td.shape[-1])
            returns.append(ret)
            lengths.append(length)
    mean = sum(returns) / len(returns)
    std = math.sqrt(sum((r - mean) ** 2 for r in returns) / len(returns))
    return {"return": mean, "return_std": std, "length": sum(lengths) / len(lengths), "returns": returns}
