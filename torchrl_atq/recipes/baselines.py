"""The offline baselines of the paper's Table 1 through TorchRL's own losses, for the offline recipe.

``algo=`` (``conf/algo/*.yaml``) picks the algorithm:

* ``atq``, ``sac_n``: the SAC-N backbone, :class:`~torchrl_atq.loss.ATQSACLoss` with the actor term of
  the estimator group (``sac_n``: ``estimator=sac``, exactly TorchRL's SACLoss with N critics);
* ``cql``: :class:`torchrl.objectives.CQLLoss` (two critics, conservative penalty on sampled actions);
  with an estimator other than ``sac`` (``algo=cql estimator=atq``) :class:`~torchrl_atq.sac_family.ATQCQLLoss`,
  CQLLoss with the shared-point actor term (label ``cql-atq``);
* ``iql``: :class:`torchrl.objectives.IQLLoss` (critics, a state-value network fit by expectile
  regression, advantage-weighted actor), with :func:`make_value_network`;
* ``bc``: :class:`torchrl.objectives.BCLoss` (the actor's negative log-likelihood of the dataset actions).

Nothing here re-implements a loss: the recipe builds these objects and trains them through the one
update step (:class:`~torchrl_atq.recipes.update.SACUpdate`, summing :func:`update_loss_keys`).

Examples:
    >>> import torch
    >>> from omegaconf import OmegaConf
    >>> from torchrl.data import Bounded
    >>> from torchrl_atq.recipes.models import make_sac_models
    >>> spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
    >>> actor, qvalue = make_sac_models(3, spec, num_cells=16)
    >>> cfg = OmegaConf.create({"algo": {"name": "iql", "temperature": 3.0, "expectile": 0.7, "num_qvalue_nets": 2},
    ...     "network": {"num_cells": 16, "depth": 2, "activation": "relu"}, "optim": {"gamma": 0.99},
    ...     "loss": {"deactivate_vmap": False}, "estimator": {"kind": "sac"}})
    >>> loss = make_baseline_loss(cfg, actor, qvalue, obs_dim=3)
    >>> type(loss).__name__, algo_label(cfg), update_loss_keys("cql")
    ('IQLLoss', 'iql', ('loss_actor', 'loss_qvalue', 'loss_cql', 'loss_alpha', 'loss_alpha_prime'))
"""

from __future__ import annotations

import torch
from torchrl.modules import MLP, ValueOperator
from torchrl.objectives import BCLoss, CQLLoss, IQLLoss

from torchrl_atq.recipes.models import _activation, actor_term_kwargs, shared_point_settings
from torchrl_atq.sac_family import ATQCQLLoss

__all__ = [
    "BASELINE_ALGOS",
    "OFFLINE_ALGOS",
    "SAC_N_ALGOS",
    "algo_label",
    "make_baseline_loss",
    "make_value_network",
    "update_loss_keys",
]

#: the SAC-N family: ATQSACLoss with the estimator group's actor term
SAC_N_ALGOS = ("atq", "sac_n")
#: TorchRL's losses for the paper's other baselines
BASELINE_ALGOS = ("cql", "iql", "bc")
OFFLINE_ALGOS = (*SAC_N_ALGOS, *BASELINE_ALGOS)


def algo_label(cfg) -> str:
    """The algorithm a run trains, as the study tables name it: ``cql``, ``iql``, ``bc`` (``cql-atq``: CQL
    with the ATQ actor term); in the SAC-N family ``sac_n`` for SAC's one-sample actor term, else the
    estimator kind (``atq``, ``qmc``, ...)."""
    name = str(cfg.algo.name)
    if name == "cql" and cfg.estimator.kind != "sac":
        return f"cql-{cfg.estimator.kind}"  # CQL with the shared-point actor term (ATQCQLLoss)
    if name in BASELINE_ALGOS:
        return name
    return "sac_n" if cfg.estimator.kind == "sac" else str(cfg.estimator.kind)


def update_loss_keys(name: str) -> tuple[str, ...] | None:
    """The outputs the update step sums for algorithm ``name`` (None: every ``loss_*``). CQL's
    ``loss_actor_bc`` is CQLLoss's behaviour-cloning warm-up term (CORL's bc_steps = 0: never used)."""
    if name == "cql":
        return ("loss_actor", "loss_qvalue", "loss_cql", "loss_alpha", "loss_alpha_prime")
    return None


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


def make_baseline_loss(cfg, actor, qvalue, *, obs_dim: int, device: torch.device | str = "cpu"):
    """TorchRL's loss for ``cfg.algo.name`` in :data:`BASELINE_ALGOS`, with the settings of ``cfg.algo``
    (``conf/algo/<name>.yaml``), ``cfg.optim.gamma`` for the TD(0) target and ``cfg.network`` for
    IQL's value network."""
    algo = cfg.algo
    if algo.name == "bc":
        return BCLoss(actor)
    if algo.name == "cql":
        # CQLLoss, or with another estimator ATQCQLLoss: CQL with the recipe's shared-point actor term
        atq = {} if cfg.estimator.kind == "sac" else actor_term_kwargs(**shared_point_settings(cfg), device=device)
        loss = (ATQCQLLoss if atq else CQLLoss)(
            actor,
            qvalue,
            **atq,
            loss_function="l2",
            alpha_init=float(cfg.optim.get("alpha_init", 1.0)),
            min_q_weight=float(algo.min_q_weight),
            temperature=float(algo.temperature),
            num_random=int(algo.num_random),
            with_lagrange=bool(algo.with_lagrange),
            lagrange_thresh=float(algo.lagrange_thresh),
            max_q_backup=bool(algo.max_q_backup),
            deterministic_backup=bool(algo.deterministic_backup),
            deactivate_vmap=bool(cfg.loss.deactivate_vmap),
        )
    elif algo.name == "iql":
        net = cfg.network
        value = make_value_network(
            obs_dim, num_cells=net.num_cells, depth=net.depth, activation=net.activation, device=device
        )
        loss = IQLLoss(
            actor,
            qvalue,
            value,
            num_qvalue_nets=int(algo.num_qvalue_nets),
            loss_function="l2",
            temperature=float(algo.temperature),
            expectile=float(algo.expectile),
            deactivate_vmap=bool(cfg.loss.deactivate_vmap),
        )
    else:
        raise ValueError(f"algo.name must be one of {', '.join(map(repr, BASELINE_ALGOS))}, got {algo.name!r}.")
    loss.make_value_estimator(gamma=float(cfg.optim.gamma))
    return loss
