"""Deprecated old path of :mod:`torchrl_atq.recipes.trained_models`
(a trained run's loss, actor or evaluation policy, rebuilt from its checkpoint).

It re-exports that module's public names and warns (``DeprecationWarning``) when imported; import
them from :mod:`torchrl_atq.recipes.trained_models`.
"""

import importlib
import warnings

_moved = importlib.import_module("torchrl_atq.recipes.trained_models")
#: the moved module's public names, the same objects
__all__ = list(_moved.__all__)
globals().update({name: getattr(_moved, name) for name in __all__})

warnings.warn(
    "torchrl_atq.recipes.restore moved to torchrl_atq.recipes.trained_models: import from there "
    "(this old path will be removed in a later release).",
    DeprecationWarning,
    stacklevel=2,
)
