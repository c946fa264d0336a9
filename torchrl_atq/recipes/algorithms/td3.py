"""Online ``algo=td3``: TD3 (Fujimoto et al. 2018) through TorchRL's ``TD3Loss``. A deterministic tanh
actor, twin critics and their targets; the target action smoothed by Gaussian noise (``algo.policy_noise``
0.2, clipped at ``algo.noise_clip`` 0.5); the actor and the targets updated on every second update
(``policy_delay`` 2), the critics on every update; exploration by Gaussian noise of ``algo.exploration_noise``
(0.1) times the half-range of the action bounds, added at collection only (the evaluation is deterministic).
The settings are Fujimoto's author implementation (lr 3e-4, batch 256, tau 0.005, 256 x 256, 25k random
frames), which the recipe's defaults already are."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictSequential
from torchrl.modules import AdditiveGaussianModule
from torchrl.objectives import TD3Loss

from torchrl_atq.recipes.algorithms.base import Algorithm, register
from torchrl_atq.recipes.training.models import deterministic_actor_critic

#: the deterministic actor and the critic of the recipe's ``network`` sizes
make_models = deterministic_actor_critic


def gaussian_exploration(settings, actor, action_spec, device):
    """``actor`` followed by TorchRL's ``AdditiveGaussianModule``: N(0, (sigma x half-range)^2) per action,
    ``sigma = algo.exploration_noise`` (not annealed), the result projected onto the bounds; it acts
    under ``ExplorationType.RANDOM`` (the collector) and not under ``DETERMINISTIC`` (the evaluation)."""
    spec = action_spec.to(device)
    half_range = ((spec.space.high - spec.space.low) / 2).to(torch.get_default_dtype())
    if bool((half_range == half_range.flatten()[0]).all()):  # one bound for every action: a number
        half_range = float(half_range.flatten()[0])
    sigma = float(settings["exploration_noise"])
    noise = AdditiveGaussianModule(
        spec, sigma_init=sigma, sigma_end=sigma, annealing_num_steps=1, std=half_range, safe=True, device=device
    )
    return TensorDictSequential(actor, noise)


def make_loss(settings, actor, qvalue, common):
    loss = TD3Loss(
        actor,
        qvalue,
        action_spec=actor.spec,
        num_qvalue_nets=2,
        policy_noise=float(settings["policy_noise"]),
        noise_clip=float(settings["noise_clip"]),
        loss_function="l2",
        deactivate_vmap=bool(common["deactivate_vmap"]),
    )
    loss.make_value_estimator(gamma=float(common["gamma"]))
    return loss


def check(settings, c) -> None:
    c.number("algo.exploration_noise", settings.get("exploration_noise"), low=0.0)
    c.number("algo.policy_noise", settings.get("policy_noise"), low=0.0)
    c.number("algo.noise_clip", settings.get("noise_clip"), low=0.0)


register(
    Algorithm(
        name="td3",
        summary="TD3: a deterministic actor, twin critics, target smoothing, delayed updates (TorchRL's TD3Loss)",
        make_loss=make_loss,
        make_models=make_models,
        make_exploration=gaussian_exploration,
        logged_keys=("loss_actor", "loss_qvalue"),
        # TD3's delayed actor and targets; TD3Loss's critic-only loss is value_loss
        update_settings={"policy_delay": 2, "delayed_target_update": True, "critic_loss": "value_loss"},
        check=check,
        settings=("exploration_noise", "policy_noise", "noise_clip"),
        recipe="online",
    )
)
