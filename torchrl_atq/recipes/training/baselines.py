"""The offline recipe's algorithm names and factories by name, over the registry of
:mod:`torchrl_atq.recipes.algorithms` (one module per algorithm there; these names stay for callers).

``algo=`` (``conf/offline/algo/*.yaml``) picks the algorithm:

* ``atq``, ``sac_n``: the SAC-N backbone, :class:`~torchrl_atq.loss.ATQSACLoss` with the actor term of
  the estimator group (``sac_n``: ``estimator=sac``, exactly TorchRL's SACLoss with N critics);
* ``cql``: :class:`torchrl.objectives.CQLLoss`; with another estimator (``algo=cql estimator=atq``)
  :class:`~torchrl_atq.sac_family.ATQCQLLoss` (label ``cql-atq``);
* ``iql``: :class:`torchrl.objectives.IQLLoss`, with :func:`make_value_network`;
* ``bc``: :class:`torchrl.objectives.BCLoss`;
* ``edac``: :class:`~torchrl_atq.objectives.EDACLoss` (``estimator=atq``: ATQEDACLoss, label ``edac-atq``);
* ``awac``: :class:`~torchrl_atq.objectives.AWACLoss` with CORL's Gaussian actor.

Examples:
    >>> import torch
    >>> from omegaconf import OmegaConf
    >>> from torchrl.data import Bounded
    >>> from torchrl_atq.recipes.training.models import make_sac_models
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
from omegaconf import OmegaConf

from torchrl_atq.recipes.algorithms import ALGORITHMS, get_algorithm
from torchrl_atq.recipes.algorithms.iql import make_value_network
from torchrl_atq.recipes.training.models import shared_point_settings

__all__ = [
    "BASELINE_ALGOS",
    "OFFLINE_ALGOS",
    "SAC_N_ALGOS",
    "algo_common",
    "recipe_common",
    "algo_label",
    "make_baseline_loss",
    "make_value_network",
    "update_loss_keys",
]

#: the SAC-N family: ATQSACLoss with the estimator group's actor term
SAC_N_ALGOS = ("atq", "sac_n")
#: every algorithm of the offline recipe (the registry's, in its order)
OFFLINE_ALGOS = tuple(ALGORITHMS)
#: the algorithms beside the SAC-N backbone (the study names them by algorithm, not by estimator)
BASELINE_ALGOS = tuple(name for name in OFFLINE_ALGOS if name not in SAC_N_ALGOS)


def algo_label(cfg) -> str:
    """The algorithm a run trains, as the study tables name it: ``cql``, ``iql``, ``bc``, ``edac``,
    ``awac`` (``cql-atq``, ``edac-atq``: with the ATQ actor term); in the SAC-N family ``sac_n`` for
    SAC's one-sample actor term, else the estimator kind (``atq``, ``qmc``, ...)."""
    return get_algorithm(str(cfg.algo.name)).label(str(cfg.estimator.kind))


def update_loss_keys(name: str) -> tuple[str, ...] | None:
    """The outputs the update step sums for algorithm ``name`` (None: every ``loss_*``)."""
    return get_algorithm(name).update_loss_keys


def recipe_common(cfg, *, obs_dim: int | None, device: torch.device | str = "cpu") -> dict:
    """The plain values both recipes' algorithm factories take, read from the config once: ``gamma``,
    ``num_qvalue_nets``, ``deactivate_vmap``, ``obs_dim``, ``network`` (a dict) and ``device``."""
    network = OmegaConf.to_container(cfg.network, resolve=True) if cfg.get("network") is not None else {}
    return {
        "gamma": float(cfg.optim.gamma),
        "num_qvalue_nets": int(network.get("num_qvalue_nets", 2)),
        "deactivate_vmap": bool((cfg.get("loss") or {}).get("deactivate_vmap", False)),
        "obs_dim": obs_dim,
        "network": network,
        "device": device,
    }


def algo_common(cfg, *, obs_dim: int | None, device: torch.device | str = "cpu") -> dict:
    """The offline algorithms' :func:`recipe_common` plus ``alpha_init`` and ``shared_point`` (the
    actor-term settings) where the algorithm accepts an estimator, else ``None``."""
    algorithm = get_algorithm(str(cfg.algo.name))
    return {
        **recipe_common(cfg, obs_dim=obs_dim, device=device),
        "alpha_init": float(cfg.optim.get("alpha_init", 1.0)),
        "shared_point": shared_point_settings(cfg) if algorithm.accepts_estimator else None,
    }


def algo_settings(cfg) -> dict:
    """The ``algo`` node as a plain dict (its ``name`` included)."""
    return OmegaConf.to_container(cfg.algo, resolve=True)


def make_baseline_loss(cfg, actor, qvalue, *, obs_dim: int | None = None, device: torch.device | str = "cpu"):
    """The loss of ``cfg.algo.name``, with the settings of ``cfg.algo`` (``conf/<recipe>/algo/<name>.yaml``) and
    the recipe's shared values (:func:`algo_common`)."""
    algorithm = get_algorithm(str(cfg.algo.name))
    return algorithm.make_loss(algo_settings(cfg), actor, qvalue, algo_common(cfg, obs_dim=obs_dim, device=device))
