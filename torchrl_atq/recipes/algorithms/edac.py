"""``algo=edac``: EDAC (An et al. 2021; CORL's edac.py), SAC-N plus the ensemble-gradient diversity term
weighted by ``algo.eta``, through :class:`~torchrl_atq.objectives.EDACLoss`; ``estimator=atq`` puts the
ATQ actor term on it (:class:`~torchrl_atq.sac_family.ATQEDACLoss`, label ``edac-atq``; not in the paper)."""

from __future__ import annotations

from torchrl_atq.recipes.algorithms.base import OfflineAlgorithm, register
from torchrl_atq.recipes.training.models import make_atq_loss


def make_loss(settings, actor, qvalue, common):
    return make_atq_loss(
        actor,
        qvalue,
        loss_name="edac",
        eta=float(settings["eta"]),
        **common["shared_point"],
        num_qvalue_nets=common["num_qvalue_nets"],
        alpha_init=common["alpha_init"],
        gamma=common["gamma"],
        deactivate_vmap=common["deactivate_vmap"],
        device=common["device"],
    )


def check(settings, c) -> None:
    c.number("algo.eta", settings.get("eta"), low=0.0)


register(
    OfflineAlgorithm(
        name="edac",
        summary="EDAC: SAC-N with the critics' action gradients kept diverse (weight algo.eta)",
        make_loss=make_loss,
        logged_keys=("ensemble_diversity",),
        accepts_estimator=True,
        check=check,
    )
)
