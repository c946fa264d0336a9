"""Offline transitions in TorchRL's layout, and the checks every reader and writer applies to them.

An :class:`OfflineDataset` holds a flat transition :class:`~tensordict.TensorDict`::

    observation [N, obs]  action [N, act]  episode [N] (int64)
    ("next", "observation") [N, obs]   ("next", "reward") [N, 1]
    ("next", "done" | "terminated" | "truncated") [N, 1] (bool)

built by :func:`make_transitions`. Bad data raises :class:`DatasetError`, whose message names the
file (or dataset id) and the field; the ``check_*`` / ``as_*`` helpers produce those messages.

Examples:
    >>> import torch
    >>> td = make_transitions(torch.zeros(4, 3), torch.zeros(4, 1), torch.ones(4), torch.zeros(4, 3),
    ...                       torch.tensor([0, 1, 0, 0]), torch.zeros(4), torch.tensor([0, 0, 1, 1]))
    >>> ds = OfflineDataset(td, "hdf5", "toy")
    >>> len(ds), ds.num_episodes, ds.episode_returns().tolist()
    (4, 2, [2.0, 2.0])
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

__all__ = [
    "DatasetError",
    "DatasetNotFoundError",
    "OfflineDataset",
    "as_matrix",
    "as_vector",
    "check_finite",
    "check_sizes",
    "make_transitions",
]


class DatasetError(ValueError):
    """An offline dataset that cannot be used; the message names the file (or id) and the field."""


class DatasetNotFoundError(DatasetError, FileNotFoundError):
    """An offline dataset's file or Minari directory that does not exist: a :class:`DatasetError` (the
    recipes refuse it as they refuse bad data) and a ``FileNotFoundError``."""


@dataclass
class OfflineDataset:
    """Transitions in TorchRL's layout plus what is known about where they came from.

    Attributes:
        data: the transitions, a TensorDict with batch size ``[N]`` (see the module docstring).
        source: ``"hdf5"``, ``"minari"`` or ``"d4rl"``.
        name: the file path or dataset id (used in error messages and logs).
        metadata: env id, reference scores, policy return, ... (what the source carried).

    Examples:
        >>> import torch
        >>> td = make_transitions(torch.zeros(2, 3), torch.zeros(2, 1), torch.tensor([1.0, 2.0]),
        ...                       torch.zeros(2, 3), torch.zeros(2), torch.zeros(2), torch.zeros(2))
        >>> OfflineDataset(td, "hdf5", "tiny.hdf5").summary()
        'hdf5 dataset tiny.hdf5: 2 transitions, 1 episodes, obs 3, act 1, episode return mean 3.0, min 3.0, max 3.0'
    """

    data: TensorDict
    source: str
    name: str
    metadata: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.data.batch_size[0])

    @property
    def num_episodes(self) -> int:
        """Number of distinct episodes the transitions come from."""
        return int(torch.unique(self.data["episode"]).numel()) if len(self) else 0

    @property
    def obs_dim(self) -> int:
        return int(self.data["observation"].shape[-1])

    @property
    def action_dim(self) -> int:
        return int(self.data["action"].shape[-1])

    def episode_returns(self) -> torch.Tensor:
        """Sum of rewards per episode (in episode-id order), over the transitions kept."""
        ids, inverse = torch.unique(self.data["episode"], return_inverse=True)
        out = torch.zeros(ids.numel(), dtype=torch.float64)
        out.index_add_(0, inverse, self.data["next", "reward"].reshape(-1).double())
        return out

    def summary(self) -> str:
        r = self.episode_returns()
        ret = f"episode return mean {r.mean():.1f}, min {r.min():.1f}, max {r.max():.1f}" if r.numel() else "empty"
        return (
            f"{self.source} dataset {self.name}: {len(self)} transitions, {self.num_episodes} episodes, "
            f"obs {self.obs_dim}, act {self.action_dim}, {ret}"
        )


def make_transitions(obs, act, rew, next_obs, terminated, truncated, episode) -> TensorDict:
    """The transition TensorDict of the module docstring (float32 data, bool flags, int64 episodes);
    ``done = terminated | truncated``."""
    n = obs.shape[0]
    terminated = torch.as_tensor(terminated, dtype=torch.bool).reshape(n, 1)
    truncated = torch.as_tensor(truncated, dtype=torch.bool).reshape(n, 1)
    return TensorDict(
        {
            "observation": torch.as_tensor(obs, dtype=torch.float32),
            "action": torch.as_tensor(act, dtype=torch.float32),
            "episode": torch.as_tensor(episode, dtype=torch.int64),
            "next": {
                "observation": torch.as_tensor(next_obs, dtype=torch.float32),
                "reward": torch.as_tensor(rew, dtype=torch.float32).reshape(n, 1),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
        },
        batch_size=[n],
    )


def check_finite(name: str, key: str, array: np.ndarray) -> None:
    """Raise :class:`DatasetError` naming ``name``, ``key`` and the first index of a NaN/inf value.

    Examples:
        >>> check_finite("d.hdf5", "rewards", np.array([0.0, np.nan]))  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        torchrl_atq.recipes.data.transitions.DatasetError: d.hdf5: field 'rewards' has NaN/inf values (first at ...
    """
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        bad = np.argwhere(~np.isfinite(array))[0]
        raise DatasetError(
            f"{name}: field {key!r} has NaN/inf values (first at index {tuple(int(i) for i in bad)}, "
            f"value {array[tuple(bad)]}); clean the dataset or drop those rows."
        )


def as_vector(name: str, key: str, array: np.ndarray, n: int) -> np.ndarray:
    """A per-row field of shape ``(N,)`` or ``(N, 1)`` as ``(N,)``, with ``N == n`` checked."""
    if array.ndim == 2 and array.shape[1] == 1:
        array = array[:, 0]
    if array.ndim != 1:
        raise DatasetError(f"{name}: field {key!r} must have shape (N,) or (N, 1), got {array.shape}.")
    return _check_rows(name, key, array, n)


def as_matrix(name: str, key: str, array: np.ndarray, n: int) -> np.ndarray:
    """A per-row field as ``(N, dim)`` (``(N,)`` becomes ``(N, 1)``), with ``N == n`` checked."""
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2:
        raise DatasetError(f"{name}: field {key!r} must have shape (N, dim), got {array.shape}.")
    return _check_rows(name, key, array, n)


def _check_rows(name: str, key: str, array: np.ndarray, n: int) -> np.ndarray:
    if array.shape[0] != n:
        raise DatasetError(
            f"{name}: field {key!r} has {array.shape[0]} rows but 'observations' has {n} (length mismatch)."
        )
    return array


def check_sizes(
    name: str,
    obs_dim: int,
    act_dim: int,
    expected_obs_dim: int | None,
    expected_action_dim: int | None,
    env_id: str | None,
) -> None:
    """Raise :class:`DatasetError` if the observation / action sizes are not the environment's."""
    env = f" of {env_id}" if env_id else ""
    if expected_obs_dim is not None and obs_dim != int(expected_obs_dim):
        raise DatasetError(
            f"{name}: field 'observations' has observation size {obs_dim} but the environment{env} "
            f"observes {int(expected_obs_dim)} values: the dataset is for another environment (or env version)."
        )
    if expected_action_dim is not None and act_dim != int(expected_action_dim):
        raise DatasetError(
            f"{name}: field 'actions' has action size {act_dim} but the environment{env} "
            f"takes {int(expected_action_dim)}: the dataset is for another environment."
        )
