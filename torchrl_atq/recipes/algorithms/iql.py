"""``algo=iql``: TorchRL's IQLLoss (Kostrikov et al. 2021): critics, a state-value network fit by
expectile regression, an advantage-weighted actor."""

from __future__ import annotations

import torch
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import IQLLoss

from torchrl_atq.recipes.algorithms.base import OfflineAlgorithm, register
from torchrl_atq.recipes.training.models import _activation


def make_value_network(
    obs_dim: int, *, num_cells: int, depth: int, activation: str = "relu", device: torch.device | str = "cpu"
) -> ValueOperator:
    """IQL's state-value network ``V(s)``: an MLP of ``depth`` x ``num_cells`` writing ``state_value``."""
    net = MLP(
        in_features=obs_dim,
        out_features=1,
        num_cells=[num_cells] * depth,
        activation_class=_activation(activation),
        device=device,
    )
    return ValueOperator(net, in_keys=["observation"], out_keys=["state_value"])


def make_loss(settings, actor, qvalue, common):
    net = common["network"]
    value = make_value_network(
        common["obs_dim"],
        num_cells=net["num_cells"],
        depth=net["depth"],
        activation=net["activation"],
        device=common["device"],
    )
    loss = IQLLoss(
        actor,
        qvalue,
        value,
        num_qvalue_nets=int(settings["num_qvalue_nets"]),
        loss_function="l2",
        temperature=float(settings["temperature"]),
        expectile=float(settings["expectile"]),
        deactivate_vmap=bool(common["deactivate_vmap"]),
    )
    loss.make_value_estimator(gamma=float(common["gamma"]))
    return loss


def check(settings, c) -> None:
    c.number("algo.temperature", settings.get("temperature"), low=0.0, low_open=True)
    c.number("algo.expectile", settings.get("expectile"), low=0.0, high=1.0, low_open=True, high_open=True)
    c.integer("algo.num_qvalue_nets", settings.get("num_qvalue_nets"), 1)


register(
    OfflineAlgorithm(
        name="iql",
        summary="IQL: expectile value regression and an advantage-weighted actor (TorchRL's IQLLoss)",
        make_loss=make_loss,
        logged_keys=("loss_value",),
        check=check,
    )
)
