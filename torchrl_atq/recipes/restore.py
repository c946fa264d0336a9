"""Deprecated old path of :mod:`torchrl_atq.recipes.trained_models`
(a trained run's loss, actor or evaluation policy, rebuilt from its checkpoint).

It re-exports that module's public names and warns (``DeprecationWarning``) when imported; import
them from :mod:`torchrl_atq.recipes.trained_models`.
"""

import warnings

from torchrl_atq.recipes.trained_models import (
    CALL_SETTINGS,
    EVAL_POLICIES,
    MODEL_SETTINGS,
    RecipeCheckpoint,
    actor_policy,
    eval_policy_loader,
    load_actor,
    load_loss,
    load_policy,
    read_recipe_checkpoint,
    recipe_config,
    register_eval_policy,
    run_algorithm,
)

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

warnings.warn(
    "torchrl_atq.recipes.restore moved to torchrl_atq.recipes.trained_models: import from there "
    "(this old path will be removed in a later release).",
    DeprecationWarning,
    stacklevel=2,
)
