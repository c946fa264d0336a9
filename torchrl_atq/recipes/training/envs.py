"""Gymnasium (MuJoCo) environments with the transforms the recipes use.

Examples:
    >>> env = make_env("InvertedPendulum-v5", seed=0)
    >>> td = env.rollout(3)
    >>> td["next", "episode_reward"].shape, td["observation"].dtype
    (torch.Size([3, 1]), torch.float32)
    >>> env.close()
"""

from __future__ import annotations

import contextlib
import logging
from functools import partial

import torch
from torchrl.envs import (
    ClipTransform,
    Compose,
    DoubleToFloat,
    GymEnv,
    GymWrapper,
    InitTracker,
    RewardSum,
    StepCounter,
    TransformedEnv,
)

__all__ = ["check_num_envs", "make_env", "env_specs"]


def make_env(
    name: str,
    *,
    seed: int | None = None,
    device: torch.device | str = "cpu",
    max_episode_steps: int | None = None,
    from_pixels: bool = False,
    num_envs: int = 1,
    clip_actions: bool = False,
) -> TransformedEnv:
    """A :class:`~torchrl.envs.GymEnv` with InitTracker, StepCounter, DoubleToFloat and RewardSum.

    Args:
        name: a Gymnasium id, e.g. ``"HalfCheetah-v5"``.
        seed: seeds the environment (and its spaces) if given.
        device: the env's device (MuJoCo runs on the CPU; this only moves its outputs).
        max_episode_steps: truncation length (StepCounter); ``None`` keeps Gymnasium's TimeLimit.
        from_pixels: forwarded to GymEnv.
        num_envs: ``k > 1``: ``k`` copies stepped as one env of batch size ``[k]``, TorchRL's
            :class:`~torchrl.envs.GymWrapper` over Gymnasium's ``SyncVectorEnv`` (in this process,
            auto-reset in the same step, which TorchRL reads back as a done step and a reset). Each
            copy truncates by Gymnasium's TimeLimit at ``max_episode_steps`` (at most the env's own
            limit, as with one env); seeded, copy ``i`` gets ``seed + i``.
        clip_actions: clip the actions the env is given to its action space's bounds (an inverse
            :class:`~torchrl.envs.ClipTransform`, as Gymnasium's ``ClipAction`` wrapper), for a policy
            whose samples are unbounded (a Normal actor: PPO's ``algo.distribution=normal``, RPO). The
            policy's own ``"action"`` entry is kept as sampled: its log-prob is that of the sample.

    ``RewardSum`` writes ``("next", "episode_reward")`` (the base-level scheduler reads it) and
    ``StepCounter`` ``step_count``.

    Examples:
        >>> env = make_env("HalfCheetah-v5", seed=0, num_envs=3, max_episode_steps=20)
        >>> td = env.rollout(4)
        >>> td.shape, td["next", "step_count"][:, -1].squeeze(-1).tolist()
        (torch.Size([3, 4]), [4, 4, 4])
        >>> env.close()
    """
    check_num_envs(num_envs)
    if num_envs == 1:
        base = GymEnv(name, device=device, from_pixels=from_pixels)
        counter = StepCounter(max_steps=max_episode_steps)
    else:
        if from_pixels:
            raise ValueError("from_pixels=True needs num_envs=1 (pixels of several envs side by side are not built).")
        import gymnasium as gym

        # as GymEnv + StepCounter(max_steps): Gymnasium's own limit, shortened to max_episode_steps
        default = gym.spec(name).max_episode_steps
        steps = [n for n in (default, max_episode_steps) if n is not None]
        limit = {"max_episode_steps": int(min(steps))} if steps else {}
        copies = gym.vector.SyncVectorEnv(
            [partial(gym.make, name, **limit)] * num_envs, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
        )
        with _torchrl_info_quiet():  # TorchRL logs its check rollout of the final-observation reader
            base = GymWrapper(copies, device=device)  # TransformedEnv(..., VecGymEnvTransform()): TorchRL's own
        counter = StepCounter()  # the copies truncate themselves (TimeLimit), in the step they reset
    transforms = Compose(InitTracker(), counter, DoubleToFloat(), RewardSum())
    if clip_actions:
        transforms.append(_clip_actions(name, base.action_spec.space))
    if isinstance(base, TransformedEnv):
        base.append_transform(transforms)
        env = base
    else:
        env = TransformedEnv(base, transforms)
    if seed is not None:
        env.set_seed(seed)
    return env


def _clip_actions(name: str, space) -> ClipTransform:
    """TorchRL's ClipTransform of the env's action bounds (it takes scalar bounds: one value for every
    dimension, as every MuJoCo task has)."""
    low, high = space.low.unique(), space.high.unique()
    if low.numel() != 1 or high.numel() != 1:
        raise ValueError(
            f"clip_actions=True needs the same bounds in every action dimension; {name} has low "
            f"{space.low.tolist()} and high {space.high.tolist()}."
        )
    return ClipTransform(in_keys_inv=["action"], low=float(low), high=float(high))


def check_num_envs(num_envs) -> None:
    """Refuse a number of envs stepped side by side that is not an int >= 1 (with what was given)."""
    if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be an int >= 1 (envs stepped side by side), got {num_envs!r}.")


@contextlib.contextmanager
def _torchrl_info_quiet():
    logger = logging.getLogger("torchrl")
    level = logger.level
    logger.setLevel(max(level, logging.WARNING))
    try:
        yield
    finally:
        logger.setLevel(level)


def env_specs(env) -> dict:
    """Observation / action sizes and bounds of ``env`` (what the model factories need).

    Examples:
        >>> env = make_env("InvertedPendulum-v5")
        >>> s = env_specs(env)
        >>> s["obs_dim"], s["action_dim"], float(s["action_spec"].space.high)
        (4, 1, 3.0)
        >>> env.close()
    """
    obs = env.observation_spec["observation"]
    act = env.full_action_spec[env.action_key]
    return {
        "obs_dim": int(obs.shape[-1]),
        "action_dim": int(act.shape[-1]),
        "action_spec": act,
        "observation_key": "observation",
    }
