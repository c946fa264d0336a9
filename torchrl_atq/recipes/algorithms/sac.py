"""Online ``algo=sac``: the SAC family of the online recipe (the default). Its critic loss is the ``loss``
group's (``loss=sac|crossq|tqc``: ATQSACLoss, ATQCrossQLoss, ATQTQCLoss) and its actor term the
``estimator`` group's, so ``estimator=sac`` is TorchRL's SACLoss and ``estimator=atq`` the paper's method.
Its models and loss are the recipe's SAC-family factories (:func:`~torchrl_atq.recipes.training.models.make_sac_models`,
:func:`~torchrl_atq.recipes.training.models.make_atq_loss`): ``make_loss`` and ``make_models`` are ``None`` here."""

from __future__ import annotations

from torchrl_atq.recipes.algorithms.base import Algorithm, register


def _label(kind: str) -> str:
    return kind  # the study's arms: sac, atq, qmc, ... (the estimator names the arm)


register(
    Algorithm(
        name="sac",
        summary="SAC and its family (loss=sac|crossq|tqc) with the estimator group's actor term (estimator=atq: ATQ)",
        make_loss=None,
        accepts_estimator=True,
        labels=_label,
        recipe="online",
    )
)
