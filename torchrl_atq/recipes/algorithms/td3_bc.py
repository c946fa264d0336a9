"""``algo=td3_bc``: TD3+BC (Fujimoto & Gu 2021) through TorchRL's ``TD3BCLoss``: TD3's twin critics with
target-policy smoothing (noise 0.2, clipped at 0.5), a deterministic tanh actor trained every second
update on ``-lambda Q + (pi(s) - a)^2`` with ``lambda = alpha / mean|Q|`` (``alpha`` 2.5), targets
soft-updated with the actor. As TorchRL's sota-implementations/td3_bc (and unlike the TD3+BC paper and
CORL), the states are not normalized: every algorithm of the recipe sees the same data."""

from __future__ import annotations

from torchrl.objectives import TD3BCLoss

from torchrl_atq.recipes.algorithms.base import OfflineAlgorithm, register
from torchrl_atq.recipes.training.models import deterministic_actor_critic


def make_loss(settings, actor, qvalue, common):
    loss = TD3BCLoss(
        actor,
        qvalue,
        action_spec=actor.spec,
        num_qvalue_nets=2,
        alpha=float(settings["alpha"]),
        policy_noise=float(settings["policy_noise"]),
        noise_clip=float(settings["noise_clip"]),
        loss_function="l2",
        deactivate_vmap=bool(common["deactivate_vmap"]),
    )
    loss.make_value_estimator(gamma=float(common["gamma"]))
    return loss


def check(settings, c) -> None:
    c.number("algo.alpha", settings.get("alpha"), low=0.0, low_open=True)
    c.number("algo.policy_noise", settings.get("policy_noise"), low=0.0)
    c.number("algo.noise_clip", settings.get("noise_clip"), low=0.0)


register(
    OfflineAlgorithm(
        name="td3_bc",
        summary="TD3+BC: TD3 with a behaviour-cloning term on a deterministic actor (TorchRL's TD3BCLoss)",
        make_loss=make_loss,
        make_models=deterministic_actor_critic,
        logged_keys=("bc_loss", "lmbd"),
        update_settings={"policy_delay": 2, "delayed_target_update": True},  # TD3's delayed actor and targets
        check=check,
    )
)
