"""What an algorithm of the offline recipe says about itself, and the registry that ``algo=`` reads."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ALGORITHMS", "OfflineAlgorithm", "get_algorithm", "register"]


@dataclass(frozen=True)
class OfflineAlgorithm:
    """One algorithm of the offline recipe: ``conf/algo/<name>.yaml`` plus a module of
    :mod:`torchrl_atq.recipes.algorithms` that registers one of these.

    Every field is plain data or a function of plain settings: the factories read the config and
    pass ``settings`` (the ``algo`` node as a dict) and ``common`` (the recipe's shared values:
    ``gamma``, ``alpha_init``, ``num_qvalue_nets``, ``deactivate_vmap``, ``obs_dim``, ``network``,
    ``device`` and, where ``accepts_estimator``, ``shared_point``: the actor-term keywords).

    Attributes:
        name: the ``algo.name`` it answers to.
        summary: one line for messages and docs.
        make_loss: ``(settings, actor, qvalue, common) -> loss``: the TorchRL loss (or one of
            :mod:`torchrl_atq.objectives`), its value estimator set.
        make_models: ``(settings, obs_dim, action_spec, network, device) -> (actor, qvalue)``;
            ``None``: the SAC actor (TanhNormal) and critic of the recipe's network settings.
        accepts_estimator: whether its actor term is SAC's reparameterized one, so that an
            ``estimator`` other than ``sac`` (ATQ, QMC, ...) applies to it.
        estimator_required: the ``algo`` needs that estimator kind (``atq``: the SAC-N backbone
            with the ATQ term), else ``None``.
        update_loss_keys: the outputs the update step sums (``None``: every ``loss_*``).
        logged_keys: its own outputs logged as ``train/<key>`` beside the SAC family's.
        update_settings: keywords of :class:`~torchrl_atq.recipes.update.SACUpdate` it fixes
            (TD3+BC: ``policy_delay=2``, ``delayed_target_update=True``).
        check: ``(settings, checker) -> None``: its own keys' checks (``checker.number`` ...).
        labels: ``estimator kind -> the run's label`` in the study tables.
        make_batches: offline: ``(settings, dataset, *, batch_size, device, seed, max_episode_steps) ->``
            an object whose ``sample()`` gives the next training batch (with ``state_dict`` /
            ``load_state_dict``: checkpointed with the run), drawn in place of the replay buffer of
            transitions (the Decision Transformer's trajectory segments); it may refuse the dataset
            (a ``DatasetError``, before anything is written). ``None``: the replay buffer.
        make_update: offline: ``(settings, loss) -> update`` (``update(batch) -> outputs``,
            ``state_dict`` / ``load_state_dict``, ``optimizer``, ``num_updates``) in place of the
            recipe's :class:`~torchrl_atq.recipes.update.SACUpdate` of ``optim.*``.
        make_eval_policy: offline: ``(settings, loss, dataset=None) -> policy`` evaluated in place of
            the actor (a Decision Transformer's return-conditioned context); ``dataset`` is the run's,
            ``None`` for a checkpoint's policy.
    """

    name: str
    summary: str
    make_loss: Callable[..., Any]
    make_models: Callable[..., Any] | None = None
    accepts_estimator: bool = False
    estimator_required: str | None = None
    update_loss_keys: tuple[str, ...] | None = None
    logged_keys: tuple[str, ...] = ()
    update_settings: Mapping[str, Any] = field(default_factory=dict)
    check: Callable[[Mapping, Any], None] | None = None
    labels: Callable[[str], str] | None = field(default=None)
    make_batches: Callable[..., Any] | None = None
    make_update: Callable[..., Any] | None = None
    make_eval_policy: Callable[..., Any] | None = None

    def label(self, estimator_kind: str) -> str:
        """The run's label: ``labels(kind)`` where given, else the name (``<name>-<kind>`` for an
        estimator other than ``sac`` on an algorithm that accepts one)."""
        if self.labels is not None:
            return self.labels(estimator_kind)
        if estimator_kind != "sac" and self.accepts_estimator:
            return f"{self.name}-{estimator_kind}"
        return self.name


#: ``algo.name`` -> its :class:`OfflineAlgorithm`, in registration order
ALGORITHMS: dict[str, OfflineAlgorithm] = {}


def register(algorithm: OfflineAlgorithm) -> OfflineAlgorithm:
    """Add ``algorithm`` to :data:`ALGORITHMS` (a module of this package calls it once, at import)."""
    if algorithm.name in ALGORITHMS:
        raise ValueError(f"An offline algorithm named {algorithm.name!r} is registered already.")
    ALGORITHMS[algorithm.name] = algorithm
    return algorithm


def get_algorithm(name: str) -> OfflineAlgorithm:
    """The registered algorithm ``name``, or a ``ValueError`` listing the accepted names."""
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise ValueError(f"algo.name must be one of {', '.join(map(repr, ALGORITHMS))}, got {name!r}.") from None
