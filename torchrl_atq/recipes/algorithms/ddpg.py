"""Online ``algo=ddpg``: DDPG (Lillicrap et al. 2016, as "OurDDPG" of Fujimoto et al. 2018) through TorchRL's
``DDPGLoss``. A deterministic tanh actor and one critic, each with a target network soft-updated on
every update (tau 0.005); exploration by Gaussian noise of ``algo.exploration_noise`` (0.1) times the
half-range of the bounds, or Ornstein-Uhlenbeck noise (``algo.exploration=ou``: theta ``algo.ou_theta``
0.15, sigma ``algo.ou_sigma`` 0.2, TorchRL's ``OrnsteinUhlenbeckProcessModule``), at collection only. The
settings are the recipe's defaults (lr 3e-4, batch 256, 256 x 256, 25k random frames), as OurDDPG."""

from __future__ import annotations

from tensordict.nn import TensorDictSequential
from torchrl.modules import OrnsteinUhlenbeckProcessModule
from torchrl.objectives import DDPGLoss

from torchrl_atq.recipes.algorithms.base import Algorithm, register
from torchrl_atq.recipes.algorithms.td3 import gaussian_exploration
from torchrl_atq.recipes.training.models import deterministic_actor_critic

#: the accepted values of ``algo.exploration``
EXPLORATIONS = ("gaussian", "ou")


def make_exploration(settings, actor, action_spec, device):
    """Gaussian noise (:func:`~torchrl_atq.recipes.algorithms.td3.gaussian_exploration`) or an
    Ornstein-Uhlenbeck process, its state restarted where an episode starts (the env's ``is_init`` flag)."""
    if settings["exploration"] == "gaussian":
        return gaussian_exploration(settings, actor, action_spec, device)
    noise = OrnsteinUhlenbeckProcessModule(
        action_spec.to(device),
        eps_init=1.0,
        eps_end=1.0,
        annealing_num_steps=1,
        theta=float(settings["ou_theta"]),
        sigma=float(settings["ou_sigma"]),
        safe=True,
        device=device,
    )
    return TensorDictSequential(actor, noise)


def make_loss(settings, actor, qvalue, common):
    # no prioritized replay: the batches carry no priority weights
    loss = DDPGLoss(
        actor, qvalue, loss_function="l2", delay_actor=True, delay_value=True, use_prioritized_weights=False
    )
    loss.make_value_estimator(gamma=float(common["gamma"]))
    return loss


def check(settings, c) -> None:
    if c.choice("algo.exploration", settings.get("exploration"), EXPLORATIONS):
        if settings["exploration"] == "gaussian":
            c.number("algo.exploration_noise", settings.get("exploration_noise"), low=0.0)
        else:
            c.number("algo.ou_theta", settings.get("ou_theta"), low=0.0, low_open=True)
            c.number("algo.ou_sigma", settings.get("ou_sigma"), low=0.0)


register(
    Algorithm(
        name="ddpg",
        summary="DDPG: a deterministic actor and one critic with target networks (TorchRL's DDPGLoss)",
        make_loss=make_loss,
        make_models=deterministic_actor_critic,
        make_exploration=make_exploration,
        logged_keys=("loss_actor", "loss_value"),
        check=check,
        settings=("exploration", "exploration_noise", "ou_theta", "ou_sigma"),
        recipe="online",
    )
)
