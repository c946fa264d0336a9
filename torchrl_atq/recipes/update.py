"""Deprecated old path of :mod:`torchrl_atq.recipes.training.update`
(the one gradient update step).

It re-exports that module's public names and warns (``DeprecationWarning``) when imported; import
them from :mod:`torchrl_atq.recipes.training.update`.
"""

import warnings

from torchrl_atq.recipes.training.update import ADAM_IMPLEMENTATIONS, COMPILE_SCOPES, CudaGraphUpdate, SACUpdate

__all__ = [
    "ADAM_IMPLEMENTATIONS",
    "COMPILE_SCOPES",
    "CudaGraphUpdate",
    "SACUpdate",
]

warnings.warn(
    "torchrl_atq.recipes.update moved to torchrl_atq.recipes.training.update: import from there "
    "(this old path will be removed in a later release).",
    DeprecationWarning,
    stacklevel=2,
)
