"""Trained models from a recipe checkpoint: the whole loss (actor, critics, alpha) or the actor alone.

A run of ``sota_scripts/atq_sac_online.py`` (or ``atq_sac_offline.py``) writes
``<run>/checkpoints/step_N/`` (:mod:`~torchrl_atq.recipes.run.checkpoint`): ``state.pt`` holds the
loss's state dict and ``manifest.json`` the run's resolved settings, flattened (``env.name``,
``network.*``, ``estimator.*``, ...; the same values as ``<run>/config.yaml``). :func:`load_loss`
rebuilds the env's specs, the networks and the loss from those settings with the recipes' own
factories and loads the weights through :meth:`Checkpointer.load` (checksum checked,
``torch.load(weights_only=True)``). It is how ``sota_scripts/make_dataset.py`` gets a behaviour
policy and ``benchmarks/estimator_accuracy.py`` a trained critic: train them with the online recipe,
e.g. ``python sota_scripts/atq_sac_online.py env=halfcheetah estimator=sac``. Every algorithm the
recipes train loads (online ``loss=sac|crossq|tqc``, offline every ``algo=`` of the registry): the
settings become a config (:func:`recipe_config`) that the recipes' factories read.

:func:`load_policy` gives the policy an evaluation runs (``sota_scripts/evaluate.py``): it asks the
run's algorithm (:func:`run_algorithm`) for it (:func:`eval_policy_loader`). Each algorithm the
recipes train evaluates its actor (:func:`actor_policy`): the online ``loss`` group's are registered in
:data:`EVAL_POLICIES`, and every algorithm of the offline registry (:mod:`~torchrl_atq.recipes.algorithms`)
gets its actor, or the policy its registry entry's ``make_eval_policy`` builds from the checkpoint's
loss and settings (a Decision Transformer's, conditioned on the target return its run's settings name). A
policy from elsewhere registers with :func:`register_eval_policy`: a function ``(checkpoint, device) ->
policy``, where the policy is a callable from a TensorDict holding ``"observation"`` to one holding
``"action"`` (called under ``ExplorationType.DETERMINISTIC``). PPO's actor holds its observation
statistics in its networks.

Examples:
    >>> import tempfile
    >>> from torchrl_atq.recipes.run.checkpoint import Checkpointer
    >>> from torchrl_atq.recipes.training.envs import env_specs, make_env
    >>> from torchrl_atq.recipes.training.models import make_atq_loss, make_sac_models
    >>> specs = env_specs(make_env("InvertedPendulum-v5"))
    >>> actor, qvalue = make_sac_models(specs["obs_dim"], specs["action_spec"], num_cells=8, depth=1)
    >>> settings = {"env.name": "InvertedPendulum-v5", "seed": 0, "network.num_cells": 8, "network.depth": 1,
    ...     "network.activation": "relu", "network.scale_lb": 1e-4, "network.num_qvalue_nets": 2,
    ...     "estimator.kind": "sac", "estimator.max_level": 4, "estimator.base_level": 0,
    ...     "estimator.scramble": "owen", "estimator.level_decay": 1.0, "optim.alpha_init": 1.0, "optim.gamma": 0.99}
    >>> run = tempfile.mkdtemp()
    >>> _ = Checkpointer(f"{run}/checkpoints", metadata=settings).save(
    ...     10, {"loss": make_atq_loss(actor, qvalue, estimator="sac", max_level=4, base_level=0)},
    ...     counters={"frames": 10})
    >>> loss, ckpt = load_loss(run)
    >>> ckpt.env_id, ckpt.step, loss.estimator, loss.num_qvalue_nets
    ('InvertedPendulum-v5', 10, 'sac', 2)
    >>> policy, _ = load_actor(run)
    >>> all(bool((a == b).all()) for a, b in zip(policy.parameters(), actor.parameters()))
    True
    >>> run_algorithm(ckpt), load_policy(run)[0] is not None
    ('sac', True)
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from torchrl_atq.recipes.run.checkpoint import Checkpointer, CheckpointError, read_manifest

__all__ = [
    "CALL_SETTINGS",
    "EVAL_POLICIES",
    "MODEL_SETTINGS",
    "RecipeCheckpoint",
    "actor_policy",
    "eval_policy_loader",
    "load_actor",
    "load_loss",
    "load_policy",
    "read_recipe_checkpoint",
    "recipe_config",
    "register_eval_policy",
    "run_algorithm",
]

#: the settings the models are rebuilt from (every recipe checkpoint records them)
MODEL_SETTINGS = (
    "env.name",
    "seed",
    "network.num_cells",
    "network.depth",
    "network.activation",
    "network.scale_lb",
    "network.num_qvalue_nets",
    "estimator.kind",
    "estimator.max_level",
    "estimator.base_level",
    "estimator.scramble",
    "estimator.level_decay",
    "optim.alpha_init",
    "optim.gamma",
)

#: how a rebuilt loss calls its critics, where a checkpoint does not record it (a resume may change
#: these settings, so checkpoints leave them out; they change no weight)
CALL_SETTINGS = {
    "loss.actor_critic_call": "auto",
    "loss.deactivate_vmap": False,
    "loss.actor_chunk_rows": "auto",
    "loss.actor_critic_dtype": None,
}


@dataclass
class RecipeCheckpoint:
    """What a recipe checkpoint says about its run.

    Attributes:
        path: the checkpoint directory (``<run>/checkpoints/step_N``).
        step: its step (frames online, updates offline).
        settings: the run's flattened settings (the manifest's metadata).
        counters: the run's counters at that step (frames, updates, best evaluation, ...).
    """

    path: Path
    step: int
    settings: dict[str, Any]
    counters: dict[str, Any] = field(default_factory=dict)

    @property
    def run_dir(self) -> Path:
        """The run directory (holding ``config.yaml``, ``logs/``, ``checkpoints/``)."""
        return self.path.parent.parent

    @property
    def env_id(self) -> str:
        return str(self.setting("env.name"))

    def setting(self, key: str) -> Any:
        """The value of ``key`` (e.g. ``"network.num_cells"``)."""
        if key not in self.settings:
            raise CheckpointError(f"Checkpoint {str(self.path)!r} does not record {key!r}.")
        return self.settings[key]

    def describe(self) -> str:
        return (
            f"{self.settings.get('recipe', 'recipe')} checkpoint {self.path} (step {self.step}, "
            f"{self.env_id}, estimator {self.setting('estimator.kind')})"
        )


def read_recipe_checkpoint(path: str | os.PathLike) -> RecipeCheckpoint:
    """The checkpoint that ``path`` designates (a ``step_N`` directory, a ``checkpoints/`` directory
    or a run directory: its latest checkpoint), with its settings and counters."""
    manifest = read_manifest(path)
    ckpt = RecipeCheckpoint(
        Path(manifest["path"]),
        int(manifest["step"]),
        dict(manifest.get("metadata", {})),
        dict(manifest.get("counters", {})),
    )
    missing = [k for k in MODEL_SETTINGS if k not in ckpt.settings]
    if missing:
        raise CheckpointError(
            f"Checkpoint {str(ckpt.path)!r} does not record {missing}, which rebuild its models: it was not "
            "written by sota_scripts/atq_sac_online.py or atq_sac_offline.py (their manifest.json holds the "
            "run's settings)."
        )
    return ckpt


def recipe_config(ckpt: RecipeCheckpoint):
    """The run's settings as the nested config the recipes' factories read (``network.num_cells`` ->
    ``cfg.network.num_cells``), with :data:`CALL_SETTINGS` where the checkpoint does not record them.

    Examples:
        >>> ckpt = RecipeCheckpoint(Path("run/checkpoints/step_1"), 1, {"seed": 3, "network.num_cells": 8})
        >>> cfg = recipe_config(ckpt)
        >>> cfg.seed, cfg.network.num_cells, cfg.loss.actor_critic_call
        (3, 8, 'auto')
    """
    from omegaconf import OmegaConf

    nested: dict[str, Any] = {}
    for key, value in {**CALL_SETTINGS, **ckpt.settings}.items():
        *parents, leaf = key.split(".")
        node = nested
        for name in parents:
            node = node.setdefault(name, {})
        node[leaf] = value
    return OmegaConf.create(nested)


def run_algorithm(ckpt: RecipeCheckpoint) -> str:
    """The algorithm the checkpoint's run trained: the online recipe's ``algo.name`` (``td3``, ``ddpg``,
    ``ppo``, ...) or, for its SAC family, ``loss.name`` (``sac``, ``crossq``, ``tqc``; ``sac`` where a
    checkpoint does not record it); the offline recipe's ``algo.name`` (``atq``, ``sac_n``, ``cql``, ... :
    a name of :mod:`~torchrl_atq.recipes.algorithms`)."""
    if ckpt.settings.get("recipe") == "offline":
        return str(ckpt.settings.get("algo.name") or "sac")
    algo = ckpt.settings.get("algo.name") or "sac"  # TD3, DDPG, PPO, ...; the SAC family by its loss
    return str(ckpt.settings.get("loss.name") or "sac") if algo == "sac" else str(algo)


def load_loss(path: str | os.PathLike, *, device: torch.device | str = "cpu") -> tuple[Any, RecipeCheckpoint]:
    """``(loss, checkpoint)``: the run's loss rebuilt by the recipes' factories from the checkpoint's
    settings (:func:`recipe_config`) and loaded from ``path``: an :class:`~torchrl_atq.loss.ATQSACLoss`
    (its actor, critic ensemble, target critics, ``log_alpha`` and sampler state) or its CrossQ / TQC
    form online; offline, the loss of the run's algorithm (its module of :mod:`~torchrl_atq.recipes.algorithms`).

    Raises:
        CheckpointError: no checkpoint at ``path``, a corrupt one, missing settings, or weights that
        do not fit the rebuilt networks (the message says which).
    """
    from torchrl_atq.recipes.factories import make_loss_module, make_models
    from torchrl_atq.recipes.training.envs import env_specs, make_env

    ckpt = read_recipe_checkpoint(path)
    probe = make_env(ckpt.env_id)
    specs = env_specs(probe)
    probe.close()
    for key in ("obs_dim", "action_dim"):
        if key in ckpt.settings and int(ckpt.settings[key]) != specs[key]:
            raise CheckpointError(
                f"{ckpt.describe()}: the run had {key}={ckpt.settings[key]}, {ckpt.env_id} has {specs[key]} "
                "here (another version of the environment?)."
            )
    cfg = recipe_config(ckpt)
    actor, qvalue = make_models(cfg, specs, device)
    loss = make_loss_module(cfg, actor, qvalue, device, specs=specs)
    # the checkpoint's own metadata as "this run": nothing to compare, only the weights are read
    Checkpointer(ckpt.path.parent, metadata=ckpt.settings).load(ckpt.path, {"loss": loss}, restore_rng=False)
    return loss, ckpt


def load_actor(path: str | os.PathLike, *, device: torch.device | str = "cpu") -> tuple[Any, RecipeCheckpoint]:
    """``(actor, checkpoint)``: the run's policy (a TorchRL ``ProbabilisticActor`` with the trained
    weights), e.g. for rollouts; see :func:`load_loss`. It is the loss's ``actor_network``, whose
    parameters are the loss's ``actor_network_params``."""
    loss, ckpt = load_loss(path, device=device)
    return loss.actor_network, ckpt


def actor_policy(ckpt: RecipeCheckpoint, device: torch.device | str = "cpu"):
    """The evaluation policy of every algorithm the recipes train: the trained actor (:func:`load_actor`)."""
    return load_actor(ckpt.path, device=device)[0]


#: each algorithm's evaluation policy (:func:`run_algorithm` -> ``(checkpoint, device) -> policy``)
EVAL_POLICIES: dict[str, Callable[[RecipeCheckpoint, torch.device | str], Any]] = {}


def register_eval_policy(*algorithms: str):
    """Register the decorated ``(checkpoint, device) -> policy`` as the evaluation policy of ``algorithms``.

    Examples:
        >>> @register_eval_policy("my_algo")
        ... def my_policy(ckpt, device="cpu"):
        ...     return actor_policy(ckpt, device)
        >>> EVAL_POLICIES["my_algo"] is my_policy
        True
        >>> del EVAL_POLICIES["my_algo"]
    """

    def register(fn):
        for name in algorithms:
            EVAL_POLICIES[name] = fn
        return fn

    return register


register_eval_policy("sac", "crossq", "tqc")(actor_policy)  # the online recipe's loss group


def eval_policy_loader(ckpt: RecipeCheckpoint) -> Callable[[RecipeCheckpoint, torch.device | str], Any]:
    """The ``(checkpoint, device) -> policy`` of the checkpoint's algorithm: the one it registered in
    :data:`EVAL_POLICIES`, else, for an algorithm of the offline recipe's registry
    (:mod:`~torchrl_atq.recipes.algorithms`), its actor (:func:`actor_policy`).

    Raises:
        CheckpointError: an algorithm with neither (the message lists the known ones).
    """
    from torchrl_atq.recipes.algorithms import ALGORITHMS, ONLINE_ALGORITHMS

    algorithm = run_algorithm(ckpt)
    if algorithm in EVAL_POLICIES:
        return EVAL_POLICIES[algorithm]
    offline = ckpt.settings.get("recipe") == "offline"
    registry = ALGORITHMS if offline else ONLINE_ALGORITHMS
    # online: an algorithm of the registry by its algo.name (a SAC-family run is named by its loss)
    if algorithm in registry and (offline or ckpt.settings.get("algo.name") == algorithm):
        make_eval_policy = getattr(registry[algorithm], "make_eval_policy", None)
        return actor_policy if make_eval_policy is None else _algorithm_policy(make_eval_policy)
    known = sorted({*EVAL_POLICIES, *ALGORITHMS, *ONLINE_ALGORITHMS})
    raise CheckpointError(
        f"{ckpt.describe()} was trained by algorithm {algorithm!r}, which has no evaluation policy here; "
        f"known: {', '.join(known)} (torchrl_atq.recipes.trained_models.register_eval_policy adds one)."
    )


def _algorithm_policy(make_eval_policy: Callable[..., Any]) -> Callable[[RecipeCheckpoint, torch.device | str], Any]:
    """The ``(checkpoint, device) -> policy`` of an algorithm that evaluates a policy of its own (the
    registry's ``make_eval_policy``: DT's conditioned on its stored target return): the checkpoint's
    loss rebuilt and loaded, handed to it with the algorithm's settings (``algo.*``)."""

    def policy(ckpt: RecipeCheckpoint, device: torch.device | str = "cpu"):
        loss, _ = load_loss(ckpt.path, device=device)
        settings = {key[len("algo.") :]: value for key, value in ckpt.settings.items() if key.startswith("algo.")}
        return make_eval_policy(settings, loss)

    return policy


def load_policy(path: str | os.PathLike, *, device: torch.device | str = "cpu") -> tuple[Any, RecipeCheckpoint]:
    """``(policy, checkpoint)``: the evaluation policy of the checkpoint's algorithm
    (:func:`eval_policy_loader`), loaded from ``path`` (a run dir: its latest checkpoint).

    Raises:
        CheckpointError: no recipe checkpoint at ``path``, or one of an algorithm with no evaluation policy.
    """
    ckpt = read_recipe_checkpoint(path)
    return eval_policy_loader(ckpt)(ckpt, device), ckpt
