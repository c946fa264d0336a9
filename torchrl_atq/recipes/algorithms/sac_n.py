"""``algo=sac_n`` and ``algo=atq``: the SAC-N backbone (An et al. 2021; CORL's sac_n.py), N critics and
the min over the ensemble, with the actor term of the estimator group. ``algo=atq`` is kept as the
name of SAC-N with ``estimator=atq`` (the paper's offline method; conf/offline/algo/atq.yaml sets it)."""

from __future__ import annotations

from torchrl_atq.recipes.algorithms.base import OfflineAlgorithm, register
from torchrl_atq.recipes.training.models import make_atq_loss


def make_loss(settings, actor, qvalue, common):
    """ATQSACLoss with the recipe's actor term (``estimator=sac``: exactly TorchRL's SACLoss)."""
    return make_atq_loss(
        actor,
        qvalue,
        loss_name="sac",
        **common["shared_point"],
        num_qvalue_nets=common["num_qvalue_nets"],
        alpha_init=common["alpha_init"],
        gamma=common["gamma"],
        deactivate_vmap=common["deactivate_vmap"],
        device=common["device"],
    )


def _label(kind: str) -> str:
    return "sac_n" if kind == "sac" else kind  # the study's arms: sac_n, atq, qmc, ...


for _name, _summary in (
    ("atq", "ATQ on the SAC-N backbone (the paper's offline method): SAC-N with estimator=atq"),
    ("sac_n", "SAC-N: N critics, the min over them, SAC's actor term (any estimator)"),
):
    register(OfflineAlgorithm(name=_name, summary=_summary, make_loss=make_loss, accepts_estimator=True, labels=_label))
