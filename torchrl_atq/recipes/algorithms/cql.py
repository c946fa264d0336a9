"""``algo=cql``: TorchRL's CQLLoss (Kumar et al. 2020) with CORL's settings; ``estimator=atq`` gives
ATQCQLLoss, CQL with the shared-point actor term (label ``cql-atq``)."""

from __future__ import annotations

from torchrl.objectives import CQLLoss

from torchrl_atq.recipes.algorithms.base import OfflineAlgorithm, register
from torchrl_atq.recipes.training.models import actor_term_kwargs
from torchrl_atq.sac_family import ATQCQLLoss


def make_loss(settings, actor, qvalue, common):
    shared = common.get("shared_point") or {}
    atq = {} if shared.get("estimator", "sac") == "sac" else actor_term_kwargs(**shared, device=common["device"])
    loss = (ATQCQLLoss if atq else CQLLoss)(
        actor,
        qvalue,
        **atq,
        loss_function="l2",
        alpha_init=float(common["alpha_init"]),
        min_q_weight=float(settings["min_q_weight"]),
        temperature=float(settings["temperature"]),
        num_random=int(settings["num_random"]),
        with_lagrange=bool(settings["with_lagrange"]),
        lagrange_thresh=float(settings["lagrange_thresh"]),
        max_q_backup=bool(settings["max_q_backup"]),
        deterministic_backup=bool(settings["deterministic_backup"]),
        deactivate_vmap=bool(common["deactivate_vmap"]),
    )
    loss.make_value_estimator(gamma=float(common["gamma"]))
    return loss


def check(settings, c) -> None:
    c.number("algo.min_q_weight", settings.get("min_q_weight"), low=0.0)
    c.number("algo.temperature", settings.get("temperature"), low=0.0, low_open=True)
    c.integer("algo.num_random", settings.get("num_random"), 1)
    c.number("algo.lagrange_thresh", settings.get("lagrange_thresh"))


register(
    OfflineAlgorithm(
        name="cql",
        summary="CQL: two critics with the conservative penalty on sampled actions (TorchRL's CQLLoss)",
        make_loss=make_loss,
        logged_keys=("loss_cql",),
        accepts_estimator=True,
        # CQLLoss's loss_actor_bc is its behaviour-cloning warm-up term (CORL's bc_steps = 0: never used)
        update_loss_keys=("loss_actor", "loss_qvalue", "loss_cql", "loss_alpha", "loss_alpha_prime"),
        check=check,
    )
)
