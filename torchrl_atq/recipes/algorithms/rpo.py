"""``algo=rpo``: Robust Policy Optimization (Rahman & Xue 2022; CleanRL's rpo_continuous_action.py): PPO
whose actor mean is perturbed by ``U(-alpha, alpha)`` noise (``algo.rpo_alpha``, 0.5) when the stored
actions are evaluated again in the update, as CleanRL's ``get_action_and_value`` does when it is given
an action. The collection and the evaluation use the unperturbed actor.

The actor is CleanRL's: a Normal in action space (``algo.distribution=normal``) whose samples the env
clips to the action bounds, the noise added to its mean, one draw per frame and action dimension at
each update, from the learner's generator (saved with its state). Everything else is
:mod:`~torchrl_atq.recipes.algorithms.ppo`'s (TorchRL's PPO settings).

With PPO's TanhNormal actor instead (``algo.distribution=tanh_normal``), the noise lands on the
pre-tanh mean: the perturbation pushes the scale up, as RPO intends, but a pre-tanh scale near 2
saturates the tanh, so the actions are nearly ``+-1`` whatever the mean, and the policy stops learning
(a Hopper-v5 run's returns fell from 3400 to 40 after 650k frames with a scale of 1.9-2.1 on two of
its three dimensions; docs/results/online_baselines_reference.md).
"""

from __future__ import annotations

import contextlib

import torch
from torch import nn

from torchrl_atq.recipes.algorithms import ppo
from torchrl_atq.recipes.algorithms.base import Algorithm, register

__all__ = ["DEFAULTS", "UniformLocNoise", "check", "make_learner", "make_loss", "make_models"]

#: PPO's loss (``ClipPPOLoss``): the perturbation is in the actor
make_loss = ppo.make_loss


class UniformLocNoise(nn.Module):
    """Adds ``U(-alpha, alpha)`` noise to its input inside :meth:`perturbing`; the identity elsewhere.

    Args:
        alpha: the noise's half-width.

    Examples:
        >>> noise = UniformLocNoise(0.5)
        >>> loc = torch.zeros(2, 3)
        >>> bool((noise(loc) == loc).all())
        True
        >>> with noise.perturbing(torch.Generator().manual_seed(0)):
        ...     z = noise(loc)
        >>> bool((z.abs() <= 0.5).all() and (z != 0).all()), noise.active
        (True, False)
    """

    def __init__(self, alpha: float) -> None:
        super().__init__()
        self.alpha = float(alpha)
        self.active = False
        self._generator: torch.Generator | None = None

    @contextlib.contextmanager
    def perturbing(self, generator: torch.Generator):
        """Perturb every forward call inside the block, drawing the noise from ``generator`` (CPU)."""
        self.active, self._generator = True, generator
        try:
            yield self
        finally:
            self.active, self._generator = False, None

    def forward(self, loc: torch.Tensor) -> torch.Tensor:
        if not self.active or self.alpha == 0.0:
            return loc
        u = torch.rand(loc.shape, generator=self._generator, dtype=loc.dtype)
        return loc + (2.0 * u - 1.0).to(loc.device) * self.alpha

    def extra_repr(self) -> str:
        return f"alpha={self.alpha:g}"


def make_models(settings, obs_dim, action_spec, network, device):
    """PPO's networks (``algo.distribution``: Normal by default) with a :class:`UniformLocNoise` of
    ``algo.rpo_alpha`` on the actor's loc."""
    return ppo.build_models(settings, obs_dim, action_spec, device, loc_module=UniformLocNoise(settings["rpo_alpha"]))


def make_learner(settings, loss, common) -> ppo.PPOLearner:
    """PPO's learner, its loss computed with the actor's :class:`UniformLocNoise` active."""
    noise = ppo.find_module(loss.actor_network, UniformLocNoise)
    if noise is None:
        raise ValueError("algo=rpo needs an actor built by rpo.make_models (with a UniformLocNoise on its loc).")
    return ppo.PPOLearner(loss, perturbation=noise, **ppo.learner_kwargs(settings, common))


#: ``conf/algo/rpo.yaml``'s settings: PPO's with CleanRL's Normal actor, and ``rpo_alpha``
DEFAULTS = {**ppo.DEFAULTS, "name": "rpo", "distribution": "normal", "rpo_alpha": 0.5}


def check(settings, c) -> None:
    """PPO's checks and ``algo.rpo_alpha >= 0``."""
    ppo.check(settings, c)
    c.number("algo.rpo_alpha", settings.get("rpo_alpha"), low=0.0)


register(
    Algorithm(
        name="rpo",
        summary="RPO: PPO with U(-alpha, alpha) noise on the actor mean in the update (CleanRL's RPO)",
        make_loss=make_loss,
        make_models=make_models,
        accepts_estimator=False,
        logged_keys=ppo.LOGGED_KEYS,
        check=check,
        settings=tuple(k for k in DEFAULTS if k != "name"),
        recipe="online",
        make_learner=make_learner,
    )
)
