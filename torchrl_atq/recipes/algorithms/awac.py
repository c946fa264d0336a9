"""``algo=awac``: AWAC (Nair et al. 2020; CORL's awac.py) through :class:`~torchrl_atq.objectives.AWACLoss`:
twin critics without entropy, an actor fit by the advantage-weighted likelihood of the dataset's actions
(``exp(A / algo.awac_lambda)``, clipped at ``algo.exp_adv_max``). As CORL, the actor is a Gaussian with a
state-independent standard deviation and no tanh (the dataset's actions at the bounds keep a finite
likelihood); its actions are clipped to the bounds."""

from __future__ import annotations

import math

from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.modules import MLP, IndependentNormal, ProbabilisticActor

from torchrl_atq.objectives import AWACLoss
from torchrl_atq.recipes.algorithms.base import OfflineAlgorithm, register
from torchrl_atq.recipes.training.models import _activation, make_sac_models, network_sizes

LOG_STD_BOUNDS = (-20.0, 2.0)  # CORL's AWAC actor clamps its log-std to these


class _BoundedStateIndependentScale(AddStateIndependentNormalScale):
    """TensorDict's state-independent scale ``exp(log_std)``, bounded to ``exp`` of
    :data:`LOG_STD_BOUNDS` on both sides (TensorDict's bounds it below only); its parameter is the same,
    so its state dict is too."""

    def __init__(self, action_dim: int, *, device=None) -> None:
        low, self.scale_ub = (math.exp(b) for b in LOG_STD_BOUNDS)
        super().__init__(action_dim, scale_mapping="exp", scale_lb=low, device=device)

    def forward(self, loc, *others):
        loc, scale, *rest = super().forward(loc, *others)
        return (loc, scale.clamp_max(self.scale_ub), *rest)


def make_models(settings, obs_dim, action_spec, network, device):
    """CORL's actor (an MLP for the mean, one learned log-std per action dimension, initialised at 0)
    and the recipe's critic."""
    _, qvalue = make_sac_models(obs_dim, action_spec, **network_sizes(network), device=device)
    action_dim = int(action_spec.shape[-1])
    net = nn.Sequential(
        MLP(
            in_features=obs_dim,
            out_features=action_dim,
            num_cells=[network["num_cells"]] * network["depth"],
            activation_class=_activation(network["activation"]),
            device=device,
        ),
        _BoundedStateIndependentScale(action_dim, device=device),  # exp(log_std), log_std in [-20, 2]
    )
    actor = ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec.to(device),
        distribution_class=IndependentNormal,
        safe=True,  # actions clipped to the bounds, in collection and evaluation alike
        return_log_prob=False,
        default_interaction_type="random",
    )
    return actor, qvalue


def make_loss(settings, actor, qvalue, common):
    return AWACLoss(
        actor,
        qvalue,
        num_qvalue_nets=int(settings["num_qvalue_nets"]),
        awac_lambda=float(settings["awac_lambda"]),
        exp_adv_max=float(settings["exp_adv_max"]),
        gamma=float(common["gamma"]),
    )


def check(settings, c) -> None:
    c.number("algo.awac_lambda", settings.get("awac_lambda"), low=0.0, low_open=True)
    c.number("algo.exp_adv_max", settings.get("exp_adv_max"), low=0.0, low_open=True)
    c.integer("algo.num_qvalue_nets", settings.get("num_qvalue_nets"), 1)


register(
    OfflineAlgorithm(
        name="awac",
        summary="AWAC: twin critics and an advantage-weighted actor, no entropy (CORL's settings)",
        make_loss=make_loss,
        logged_keys=("weight_mean", "advantage_mean"),
        make_models=make_models,
        check=check,
    )
)
