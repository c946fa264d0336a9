"""Deprecated old path of :mod:`torchrl_atq.recipes.training.models`
(the SAC actor / critic and ATQ loss factories).

It re-exports that module's public names and warns (``DeprecationWarning``) when imported; import
them from :mod:`torchrl_atq.recipes.training.models`.
"""

import importlib
import warnings

_moved = importlib.import_module("torchrl_atq.recipes.training.models")
#: the moved module's public names, the same objects
__all__ = list(_moved.__all__)
globals().update({name: getattr(_moved, name) for name in __all__})

warnings.warn(
    "torchrl_atq.recipes.models moved to torchrl_atq.recipes.training.models: import from there "
    "(this old path will be removed in a later release).",
    DeprecationWarning,
    stacklevel=2,
)
