"""What an algorithm of a recipe says about itself, and the registries that ``algo=`` reads: one per recipe
(:data:`ALGORITHMS` for the offline recipe, :data:`ONLINE_ALGORITHMS` for the online one), filled by the
modules of this package as they are imported."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = ["ALGORITHMS", "RECIPES", "Algorithm", "OfflineAlgorithm", "ONLINE_ALGORITHMS", "get_algorithm", "register"]

#: the recipes an algorithm can belong to
RECIPES = ("offline", "online")


@dataclass(frozen=True)
class Algorithm:
    """One algorithm of a recipe: ``conf/<recipe>/algo/<name>.yaml`` plus a module of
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
        update_settings: keywords of :class:`~torchrl_atq.recipes.training.update.SACUpdate` it fixes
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
            recipe's :class:`~torchrl_atq.recipes.training.update.SACUpdate` of ``optim.*``.
        make_eval_policy: offline: ``(settings, loss, dataset=None) -> policy`` evaluated in place of
            the actor (a Decision Transformer's return-conditioned context); ``dataset`` is the run's,
            ``None`` for a checkpoint's policy.
        recipe: ``"offline"`` (default) or ``"online"``: the registry it joins.
        make_exploration: online, off-policy: ``(settings, actor, action_spec, device) -> policy``, the
            collector's policy (e.g. a deterministic actor plus Gaussian noise); ``None``: the actor.
        settings: the keys of its ``algo`` node besides ``name`` (``conf/<recipe>/algo/<name>.yaml``); the online
            recipe refuses others (``+algo.exploration_noise=0.1`` with ``algo=sac``) and says whose they are.
        make_learner: online, on-policy: ``(settings, loss, common) -> learner``, which trains on each
            collected batch itself (``learner.frames_per_batch``, ``learner.learn(batch) -> dict``,
            ``state_dict`` / ``load_state_dict``); ``None``: the replay buffer and
            :class:`~torchrl_atq.recipes.training.update.SACUpdate` of the off-policy loop.

    Examples:
        >>> from torchrl_atq.recipes.algorithms import get_algorithm
        >>> td3 = get_algorithm("td3", recipe="online")
        >>> td3.recipe, td3.accepts_estimator, dict(td3.update_settings)["policy_delay"]
        ('online', False, 2)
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
    recipe: str = "offline"
    make_exploration: Callable[..., Any] | None = None
    make_learner: Callable[..., Any] | None = None
    settings: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.recipe not in RECIPES:
            raise ValueError(f"recipe must be one of {', '.join(map(repr, RECIPES))}, got {self.recipe!r}.")

    @property
    def on_policy(self) -> bool:
        """Whether it trains on each collected batch (PPO) rather than from a replay buffer."""
        return self.make_learner is not None

    def label(self, estimator_kind: str) -> str:
        """The run's label: ``labels(kind)`` where given, else the name (``<name>-<kind>`` for an
        estimator other than ``sac`` on an algorithm that accepts one)."""
        if self.labels is not None:
            return self.labels(estimator_kind)
        if estimator_kind != "sac" and self.accepts_estimator:
            return f"{self.name}-{estimator_kind}"
        return self.name


#: the name the offline recipe's modules register with (every field is the same class)
OfflineAlgorithm = Algorithm

#: the offline recipe's ``algo.name`` -> its :class:`Algorithm`, in registration order
ALGORITHMS: dict[str, Algorithm] = {}
#: the online recipe's ``algo.name`` -> its :class:`Algorithm`, in registration order
ONLINE_ALGORITHMS: dict[str, Algorithm] = {}
_REGISTRIES = {"offline": ALGORITHMS, "online": ONLINE_ALGORITHMS}


def register(algorithm: Algorithm) -> Algorithm:
    """Add ``algorithm`` to its recipe's registry (a module of this package calls it once, at import)."""
    registry = _REGISTRIES[algorithm.recipe]
    if algorithm.name in registry:
        raise ValueError(f"An {algorithm.recipe} algorithm named {algorithm.name!r} is registered already.")
    registry[algorithm.name] = algorithm
    return algorithm


def get_algorithm(name: str, recipe: str = "offline") -> Algorithm:
    """The algorithm ``name`` of ``recipe``'s registry, or a ``ValueError`` listing the accepted names
    (and the other recipe, where the name is one of its algorithms)."""
    registry = _REGISTRIES[recipe]
    try:
        return registry[name]
    except KeyError:
        other = next((r for r, reg in _REGISTRIES.items() if r != recipe and name in reg), None)
        hint = f" ({name!r} is an algorithm of the {other} recipe)" if other else ""
        raise ValueError(
            f"algo.name must be one of {', '.join(map(repr, registry))} in the {recipe} recipe, got {name!r}{hint}."
        ) from None
