"""Deprecated old path of :mod:`torchrl_atq.recipes.training.models`
(the SAC actor / critic and ATQ loss factories).

It re-exports that module's public names and warns (``DeprecationWarning``) when imported; import
them from :mod:`torchrl_atq.recipes.training.models`.
"""

import warnings

from torchrl_atq.recipes.training.models import (
    ACTIVATIONS,
    LOSS_NAMES,
    actor_term_kwargs,
    deterministic_actor_critic,
    has_native_bf16,
    make_atq_loss,
    make_deterministic_models,
    make_sac_models,
    make_seeded_sampler,
    resolve_actor_critic_dtype,
    shared_point_settings,
)

__all__ = [
    "ACTIVATIONS",
    "LOSS_NAMES",
    "actor_term_kwargs",
    "has_native_bf16",
    "deterministic_actor_critic",
    "make_atq_loss",
    "make_deterministic_models",
    "make_sac_models",
    "make_seeded_sampler",
    "resolve_actor_critic_dtype",
    "shared_point_settings",
]

warnings.warn(
    "torchrl_atq.recipes.models moved to torchrl_atq.recipes.training.models: import from there "
    "(this old path will be removed in a later release).",
    DeprecationWarning,
    stacklevel=2,
)
