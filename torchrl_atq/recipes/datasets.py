"""Offline datasets for the SAC-N / ATQ recipe, loaded into TorchRL replay buffers.

Three sources, one result: an :class:`OfflineDataset` holding a flat transition
:class:`~tensordict.TensorDict` in TorchRL's layout::

    observation [N, obs]  action [N, act]  episode [N] (int64)
    ("next", "observation") [N, obs]   ("next", "reward") [N, 1]
    ("next", "done" | "terminated" | "truncated") [N, 1] (bool)

* :func:`read_d4rl_hdf5` -- a local D4RL-format ``.hdf5`` file read with h5py, with the semantics of
  ``d4rl.qlearning_dataset``: the next observation comes from the following row (or from
  ``next_observations`` when the file has them), rows that end in a timeout are skipped, ``done``
  is ``terminals``.
* :func:`load_minari` -- a Minari dataset from the local Minari store, read with
  ``minari.load_dataset`` (TorchRL 0.14.1's ``MinariExperienceReplay`` returns all-zero data, so it
  is not used).
* :func:`load_d4rl` -- a D4RL id through TorchRL's ``D4RLExperienceReplay`` (downloads; needs a
  network), with its zero next-observations on timeouts removed.

:func:`select_fraction` keeps a seeded random subset of whole episodes; :func:`make_replay_buffer`
puts the transitions in a :class:`~torchrl.data.TensorDictReplayBuffer`; :func:`normalized_score`
and :func:`reference_scores` give D4RL-style normalized scores.

Bad data raises :class:`DatasetError`, whose message names the file (or dataset id) and the field.
"""
from __future__ import annotations

import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

__all__ = [
    "D4RL_ENV_IDS",
    "D4RL_REF_SCORES",
    "DatasetError",
    "OfflineDataset",
    "env_family",
    "load_d4rl",
    "load_dataset",
    "load_minari",
    "make_replay_buffer",
    "normalized_score",
    "read_d4rl_hdf5",
    "reference_scores",
    "select_fraction",
    "transitions_from_episodes",
    "write_d4rl_hdf5",
    "write_minari",
]

#: D4RL reference returns (random, expert) by env family, from ``d4rl/infos.py``
#: (``REF_MIN_SCORE`` / ``REF_MAX_SCORE``; identical for every dataset of a family).
D4RL_REF_SCORES: dict[str, tuple[float, float]] = {
    "halfcheetah": (-280.178953, 12135.0),
    "hopper": (-20.272305, 3234.3),
    "walker2d": (1.629008, 4592.3),
    "ant": (-325.6, 3879.7),
}

#: The Gymnasium env each D4RL MuJoCo family is evaluated in by these recipes (-v5; D4RL used -v2
#: of the old gym envs: same bodies and rewards, observation sizes 17/11/17/27 as in D4RL).
D4RL_ENV_IDS: dict[str, str] = {
    "halfcheetah": "HalfCheetah-v5",
    "hopper": "Hopper-v5",
    "walker2d": "Walker2d-v5",
    "ant": "Ant-v5",
}

_FAMILY_ALIASES = {"halfcheetah": "halfcheetah", "cheetah": "halfcheetah", "hopper": "hopper",
                   "walker2d": "walker2d", "walker": "walker2d", "ant": "ant"}


class DatasetError(ValueError):
    """An offline dataset that cannot be used; the message names the file (or id) and the field."""


@dataclass
class OfflineDataset:
    """Transitions in TorchRL's layout plus what is known about where they came from.

    Attributes:
        data: the transitions, a TensorDict with batch size ``[N]`` (see the module docstring).
        source: ``"hdf5"``, ``"minari"`` or ``"d4rl"``.
        name: the file path or dataset id (used in error messages and logs).
        metadata: env id, reference scores, policy return, ... (what the source carried).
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
        return (f"{self.source} dataset {self.name}: {len(self)} transitions, {self.num_episodes} episodes, "
                f"obs {self.obs_dim}, act {self.action_dim}, {ret}")


# ----------------------------------------------------------------------------- scores
def env_family(name: str) -> str | None:
    """The D4RL env family named in a dataset id, env id or file name, or ``None``.

    Examples:
        >>> env_family("halfcheetah-medium-v2"), env_family("HalfCheetah-v5"), env_family("mujoco/hopper/expert-v0")
        ('halfcheetah', 'halfcheetah', 'hopper')
        >>> env_family("/data/walker2d_medium_replay.hdf5"), env_family("pen-human-v1")
        ('walker2d', None)
    """
    text = re.sub(r"[^a-z0-9]", " ", str(name).lower())
    for token in text.split():
        for prefix in ("halfcheetah", "walker2d"):
            if token.startswith(prefix):
                return prefix
        if token in _FAMILY_ALIASES:
            return _FAMILY_ALIASES[token]
    return None


def reference_scores(
    name: str | None = None,
    metadata: Mapping[str, Any] | None = None,
    ref_min_score: float | None = None,
    ref_max_score: float | None = None,
) -> tuple[float, float, str]:
    """The (min, max) returns that normalize scores, and where they came from.

    Priority: explicit ``ref_min_score`` / ``ref_max_score`` (both), then the dataset's
    ``metadata`` (Minari's ``ref_min_score`` / ``ref_max_score``, or those written by
    ``sota_scripts/make_dataset.py``), then the D4RL table for the env family named in ``name``.

    Examples:
        >>> reference_scores("halfcheetah-medium-v2")
        (-280.178953, 12135.0, 'd4rl:halfcheetah')
        >>> reference_scores("x", {"ref_min_score": 0.0, "ref_max_score": 10.0})
        (0.0, 10.0, 'metadata')
        >>> reference_scores("hopper", ref_min_score=1, ref_max_score=2)
        (1.0, 2.0, 'override')
    """
    if (ref_min_score is None) != (ref_max_score is None):
        raise ValueError("Give both ref_min_score and ref_max_score, or neither.")
    if ref_min_score is not None:
        lo, hi, origin = float(ref_min_score), float(ref_max_score), "override"
    elif metadata and metadata.get("ref_min_score") is not None and metadata.get("ref_max_score") is not None:
        lo, hi, origin = float(metadata["ref_min_score"]), float(metadata["ref_max_score"]), "metadata"
    else:
        family = None
        for candidate in (name, (metadata or {}).get("env_id"), (metadata or {}).get("dataset_id")):
            if candidate is not None and family is None:
                family = env_family(candidate)
        if family not in D4RL_REF_SCORES:
            raise ValueError(
                f"No reference scores for {name!r}: it names none of the D4RL env families "
                f"{sorted(D4RL_REF_SCORES)} and its metadata has no ref_min_score/ref_max_score. "
                "Set dataset.ref_min_score and dataset.ref_max_score."
            )
        lo, hi = D4RL_REF_SCORES[family]
        origin = f"d4rl:{family}"
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        raise ValueError(f"Reference scores must be finite with max > min, got min={lo}, max={hi} ({origin}).")
    return lo, hi, origin


def normalized_score(episode_return, ref_min_score: float, ref_max_score: float):
    """D4RL normalized score ``100 (R - min) / (max - min)`` (a float or an array like ``R``).

    Examples:
        >>> round(normalized_score(12135.0, *D4RL_REF_SCORES["halfcheetah"]), 6)
        100.0
        >>> round(normalized_score(5000.0, -280.178953, 12135.0), 2)
        42.53
    """
    scale = 100.0 / (float(ref_max_score) - float(ref_min_score))
    if isinstance(episode_return, torch.Tensor):
        return (episode_return.double() - ref_min_score) * scale
    if isinstance(episode_return, np.ndarray):
        return (episode_return.astype(np.float64) - ref_min_score) * scale
    return (float(episode_return) - ref_min_score) * scale


# ----------------------------------------------------------------------------- validation
def _check_finite(name: str, key: str, array: np.ndarray) -> None:
    if array.dtype.kind == "f" and not np.isfinite(array).all():
        bad = np.argwhere(~np.isfinite(array))[0]
        raise DatasetError(
            f"{name}: field {key!r} has NaN/inf values (first at index {tuple(int(i) for i in bad)}, "
            f"value {array[tuple(bad)]}); clean the dataset or drop those rows."
        )


def _as_vector(name: str, key: str, array: np.ndarray, n: int) -> np.ndarray:
    """A per-row field of shape (N,) or (N, 1) as (N,)."""
    if array.ndim == 2 and array.shape[1] == 1:
        array = array[:, 0]
    if array.ndim != 1:
        raise DatasetError(f"{name}: field {key!r} must have shape (N,) or (N, 1), got {array.shape}.")
    if array.shape[0] != n:
        raise DatasetError(
            f"{name}: field {key!r} has {array.shape[0]} rows but 'observations' has {n} (length mismatch)."
        )
    return array


def _as_matrix(name: str, key: str, array: np.ndarray, n: int) -> np.ndarray:
    if array.ndim == 1:
        array = array[:, None]
    if array.ndim != 2:
        raise DatasetError(f"{name}: field {key!r} must have shape (N, dim), got {array.shape}.")
    if array.shape[0] != n:
        raise DatasetError(
            f"{name}: field {key!r} has {array.shape[0]} rows but 'observations' has {n} (length mismatch)."
        )
    return array


def _check_dims(name: str, obs_key: str, obs_dim: int, act_key: str, act_dim: int,
                expected_obs_dim: int | None, expected_action_dim: int | None, env_id: str | None) -> None:
    env = f" of {env_id}" if env_id else ""
    if expected_obs_dim is not None and obs_dim != int(expected_obs_dim):
        raise DatasetError(
            f"{name}: field {obs_key!r} has observation size {obs_dim} but the environment{env} "
            f"observes {int(expected_obs_dim)} values: the dataset is for another environment (or env version)."
        )
    if expected_action_dim is not None and act_dim != int(expected_action_dim):
        raise DatasetError(
            f"{name}: field {act_key!r} has action size {act_dim} but the environment{env} "
            f"takes {int(expected_action_dim)}: the dataset is for another environment."
        )


def _transitions(obs, act, rew, next_obs, terminated, truncated, episode) -> TensorDict:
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


def _decode(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        if value.shape == ():
            return _decode(value[()])
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _read_metadata(f) -> dict[str, Any]:
    """``metadata/*`` datasets and the file's / group's attributes, flattened with '/'."""
    meta: dict[str, Any] = {k: _decode(v) for k, v in f.attrs.items()}
    if "metadata" in f:
        group = f["metadata"]
        meta.update({k: _decode(v) for k, v in group.attrs.items()})

        def visit(path, obj):
            if hasattr(obj, "shape") and obj.size <= 64:
                meta[path] = _decode(obj[()])

        group.visititems(visit)
    return meta


# ----------------------------------------------------------------------------- hdf5 (D4RL format)
def read_d4rl_hdf5(
    path: str | os.PathLike,
    *,
    expected_obs_dim: int | None = None,
    expected_action_dim: int | None = None,
    env_id: str | None = None,
    terminate_on_end: bool = False,
    use_next_observations: bool = True,
    max_episode_steps: int | None = None,
) -> OfflineDataset:
    """Read a D4RL-format ``.hdf5`` file into transitions, like ``d4rl.qlearning_dataset``.

    Fields: ``observations (N, obs)``, ``actions (N, act)``, ``rewards``, ``terminals`` (and
    ``timeouts`` if present) of shape ``(N,)`` or ``(N, 1)``; optional ``next_observations`` and
    ``metadata/*``. Semantics of ``d4rl.qlearning_dataset``:

    * row ``i`` gives ``(s_i, a_i, r_i, s'_i, terminated = terminals[i])``;
    * ``s'_i`` is ``observations[i + 1]``; files with ``next_observations`` use that field instead
      when ``use_next_observations`` (then the last row is kept; d4rl drops it);
    * rows with ``timeouts[i]`` are skipped (unless ``terminate_on_end``; they are then kept with
      ``truncated=True``); a file without ``timeouts`` gets them the way d4rl makes them, from
      ``max_episode_steps`` (the row where d4rl's step counter reaches that length, with d4rl's
      off-by-one after terminal rows), else every row is kept;
    * episode ids increase after each row with ``terminals`` or ``timeouts``.

    Args:
        path: the ``.hdf5`` file.
        expected_obs_dim, expected_action_dim: the environment's sizes; a dataset that differs is
            an error (e.g. a -v2 file with a different observation layout).
        env_id: the environment's id, only for error messages.
        terminate_on_end: keep the timeout rows (d4rl's argument of the same name).
        max_episode_steps: the env's time limit, for files without ``timeouts`` (d4rl reads it
            from the env).
        use_next_observations: use the file's ``next_observations`` when present.

    Raises:
        FileNotFoundError: no such file. DatasetError: missing field, length or size mismatch,
        NaN/inf, a file h5py cannot read.

    Examples:
        >>> import tempfile, h5py, numpy as np
        >>> tmp = tempfile.mkdtemp()
        >>> with h5py.File(f"{tmp}/tiny.hdf5", "w") as f:
        ...     f["observations"] = np.arange(12, dtype=np.float32).reshape(6, 2)
        ...     f["actions"] = np.zeros((6, 1), np.float32)
        ...     f["rewards"] = np.arange(6, dtype=np.float32)
        ...     f["terminals"] = np.array([0, 0, 1, 0, 0, 0], bool)
        ...     f["timeouts"] = np.array([0, 0, 0, 0, 1, 0], bool)
        >>> ds = read_d4rl_hdf5(f"{tmp}/tiny.hdf5")
        >>> ds.data["next", "reward"].squeeze(-1).tolist()   # row 4 (timeout) and the last row dropped
        [0.0, 1.0, 2.0, 3.0]
        >>> ds.data["next", "terminated"].squeeze(-1).tolist(), ds.data["episode"].tolist()
        ([False, False, True, False], [0, 0, 0, 1])
        >>> ds.data["next", "observation"][0].tolist()
        [2.0, 3.0]
    """
    try:
        import h5py
    except ImportError as err:  # pragma: no cover - h5py is in the [offline] extra
        raise ImportError("Reading .hdf5 datasets needs h5py: pip install 'torchrl-atq[offline]'.") from err
    path = Path(path).expanduser()
    name = str(path)
    if not path.is_file():
        raise FileNotFoundError(f"Offline dataset file not found: {name}")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        raise DatasetError(f"{name}: not a readable HDF5 file ({err}).") from err
    with f:
        for key in ("observations", "actions", "rewards", "terminals"):
            if key not in f:
                raise DatasetError(
                    f"{name}: missing field {key!r} (the file has {sorted(f.keys())}); a D4RL-format "
                    "file needs observations, actions, rewards, terminals (timeouts, next_observations optional)."
                )
        obs = np.asarray(f["observations"][()])
        if obs.ndim != 2:
            raise DatasetError(f"{name}: field 'observations' must have shape (N, obs_dim), got {obs.shape}.")
        n = obs.shape[0]
        act = _as_matrix(name, "actions", np.asarray(f["actions"][()]), n)
        rew = _as_vector(name, "rewards", np.asarray(f["rewards"][()]), n)
        term = _as_vector(name, "terminals", np.asarray(f["terminals"][()]), n).astype(bool)
        has_timeouts = "timeouts" in f
        tout = (_as_vector(name, "timeouts", np.asarray(f["timeouts"][()]), n).astype(bool)
                if has_timeouts else np.zeros(n, bool))
        next_obs = None
        if use_next_observations and "next_observations" in f:
            next_obs = _as_matrix(name, "next_observations", np.asarray(f["next_observations"][()]), n)
            if next_obs.shape[1] != obs.shape[1]:
                raise DatasetError(
                    f"{name}: field 'next_observations' has size {next_obs.shape[1]} but 'observations' "
                    f"has {obs.shape[1]}."
                )
        metadata = _read_metadata(f)
    if not has_timeouts and max_episode_steps is not None:
        # d4rl's counter, quirk included: after a kept terminal row it restarts at 1, not 0
        limit, step = int(max_episode_steps), 0
        for i in range(n):
            tout[i] = step == limit - 1
            if tout[i] and not terminate_on_end:
                step = 0
            else:
                step = (0 if (term[i] or tout[i]) else step) + 1
    for key, array in (("observations", obs), ("actions", act), ("rewards", rew), ("next_observations", next_obs)):
        if array is not None:
            _check_finite(name, key, array)
    _check_dims(name, "observations", obs.shape[1], "actions", act.shape[1],
                expected_obs_dim, expected_action_dim, env_id)
    if n == 0:
        raise DatasetError(f"{name}: field 'observations' is empty.")

    ends = term | tout
    episode = np.concatenate([[0], np.cumsum(ends[:-1])]).astype(np.int64)
    keep = np.ones(n, bool)
    if next_obs is None:
        keep[-1] = False  # no following row: no next observation
        next_obs = np.concatenate([obs[1:], obs[-1:]], 0)
    if not terminate_on_end:
        keep &= ~tout
    idx = np.nonzero(keep)[0]
    if idx.size == 0:
        raise DatasetError(f"{name}: no usable transition (every row ends in a timeout, or a single row).")
    truncated = tout[idx] & ~term[idx]
    data = _transitions(obs[idx], act[idx], rew[idx], next_obs[idx], term[idx], truncated, episode[idx])
    metadata.setdefault("num_rows", int(n))
    metadata["has_timeouts"] = has_timeouts
    return OfflineDataset(data, "hdf5", name, metadata)


# ----------------------------------------------------------------------------- minari
def transitions_from_episodes(episodes, name: str = "episodes") -> TensorDict:
    """Transitions from Minari-style episodes (``observations`` has one more row than ``actions``).

    Each episode needs ``observations (T+1, obs)``, ``actions (T, act)``, ``rewards (T,)``,
    ``terminations (T,)`` and ``truncations (T,)`` (as attributes or mapping keys). Truncated steps
    keep their real next observation (``truncated=True``, ``terminated=False``).
    """
    parts = []
    for i, ep in enumerate(episodes):
        def get(key):
            value = ep[key] if isinstance(ep, Mapping) else getattr(ep, key, None)
            if value is None:
                raise DatasetError(f"{name}: episode {i} has no field {key!r}.")
            if isinstance(value, Mapping):
                raise DatasetError(
                    f"{name}: episode {i} field {key!r} is a dict space; only Box observations/actions are supported."
                )
            return np.asarray(value)
        ep_id = int(getattr(ep, "id", i) if not isinstance(ep, Mapping) else ep.get("id", i))
        obs = get("observations")
        act = get("actions")
        t = act.shape[0] if act.ndim else 0
        label = f"{name}: episode {ep_id}"
        if obs.ndim != 2 or obs.shape[0] != t + 1:
            raise DatasetError(f"{label} field 'observations' must have shape (T+1, obs) with T={t} actions, "
                               f"got {obs.shape} (length mismatch).")
        act = _as_matrix(label, "actions", act, t)
        rew = _as_vector(label, "rewards", get("rewards"), t)
        term = _as_vector(label, "terminations", get("terminations"), t).astype(bool)
        trunc = _as_vector(label, "truncations", get("truncations"), t).astype(bool)
        for key, array in (("observations", obs), ("actions", act), ("rewards", rew)):
            _check_finite(label, key, array)
        if t == 0:
            continue
        parts.append(_transitions(obs[:-1], act, rew, obs[1:], term, trunc & ~term, np.full(t, ep_id)))
    if not parts:
        raise DatasetError(f"{name}: no transitions (no episodes, or only empty ones).")
    obs_dims = {p["observation"].shape[-1] for p in parts}
    if len(obs_dims) > 1:
        raise DatasetError(f"{name}: episodes have different observation sizes {sorted(obs_dims)}.")
    return torch.cat(parts, 0)


def load_minari(
    dataset_id: str,
    *,
    root: str | os.PathLike | None = None,
    download: bool = False,
    expected_obs_dim: int | None = None,
    expected_action_dim: int | None = None,
    env_id: str | None = None,
) -> OfflineDataset:
    """A Minari dataset from the local store (``root``, else ``$MINARI_DATASETS_PATH`` or
    ``~/.minari/datasets``), read with ``minari.load_dataset`` and turned into transitions.

    ``download=True`` lets Minari fetch a missing dataset (needs a network); by default a missing
    one is an error. Metadata: ``env_id`` (from the dataset's env spec), ``ref_min_score`` /
    ``ref_max_score`` when the dataset has them, ``dataset_id``, ``total_steps``.
    """
    try:
        import minari
        from minari.dataset.minari_dataset import MinariDataset
    except ImportError as err:
        raise ImportError("The minari source needs minari: pip install 'minari[create]'.") from err
    if root is not None:
        data_path = Path(root).expanduser() / dataset_id / "data"
        if not data_path.is_dir():
            raise FileNotFoundError(f"Minari dataset {dataset_id!r} not found under {root} (no {data_path}).")
        dataset = MinariDataset(str(data_path))
        name = str(data_path)
    else:
        try:
            dataset = minari.load_dataset(dataset_id, download=download)
        except FileNotFoundError as err:
            raise FileNotFoundError(
                f"Minari dataset {dataset_id!r} is not in the local Minari store ({err}). "
                "Create it with sota_scripts/make_dataset.py --minari-id, or set dataset.download=true (online)."
            ) from err
        name = f"minari:{dataset_id}"
    data = transitions_from_episodes(dataset.iterate_episodes(), name)
    meta = dict(dataset.storage.metadata)
    metadata = {k: _decode(meta[k]) for k in ("dataset_id", "total_steps", "total_episodes",
                                              "ref_min_score", "ref_max_score", "algorithm_name",
                                              "description", "policy_return") if k in meta}
    spec = dataset.env_spec
    if spec is not None:
        metadata["env_id"] = spec.id
    _check_dims(name, "observations", int(data["observation"].shape[-1]), "actions",
                int(data["action"].shape[-1]), expected_obs_dim, expected_action_dim, env_id)
    return OfflineDataset(data, "minari", name, metadata)


# ----------------------------------------------------------------------------- d4rl through torchrl
def _clean_torchrl_d4rl(td: TensorDict, name: str) -> TensorDict:
    """D4RLExperienceReplay's data in this module's layout: rows truncated-not-terminated dropped
    (TorchRL writes zero next observations there), episode ids from the done flags."""
    term = td["next", "terminated"].reshape(-1).bool()
    trunc = td.get(("next", "truncated"), torch.zeros_like(term)).reshape(-1).bool()
    ends = term | trunc
    episode = torch.cat([torch.zeros(1, dtype=torch.int64), ends[:-1].long().cumsum(0)])
    keep = ~(trunc & ~term)
    n = int(keep.sum())
    if n == 0:
        raise DatasetError(f"{name}: no usable transition after dropping timeouts.")
    obs = td["observation"][keep]
    act = td["action"][keep]
    for key, x in (("observation", obs), ("action", act), (("next", "observation"), td["next", "observation"][keep]),
                   (("next", "reward"), td["next", "reward"][keep])):
        _check_finite(name, str(key), x.numpy())
    return _transitions(obs, act, td["next", "reward"][keep], td["next", "observation"][keep],
                        term[keep], torch.zeros(n, dtype=torch.bool), episode[keep])


def load_d4rl(
    dataset_id: str,
    *,
    root: str | os.PathLike | None = None,
    expected_obs_dim: int | None = None,
    expected_action_dim: int | None = None,
    env_id: str | None = None,
) -> OfflineDataset:
    """A D4RL dataset by id (e.g. ``"halfcheetah-medium-v2"``) through TorchRL's
    ``D4RLExperienceReplay`` (``direct_download=True``: it downloads the file; needs a network).

    TorchRL sets the next observation to zeros wherever ``done`` (timeouts included); the timeout
    rows are dropped here, as ``d4rl.qlearning_dataset`` does.
    """
    from torchrl.data.datasets import D4RLExperienceReplay

    rb = D4RLExperienceReplay(dataset_id, batch_size=1, direct_download=True, download=True,
                              root=None if root is None else str(root))
    td = rb[:]
    data = _clean_torchrl_d4rl(td, f"d4rl:{dataset_id}")
    _check_dims(f"d4rl:{dataset_id}", "observations", int(data["observation"].shape[-1]), "actions",
                int(data["action"].shape[-1]), expected_obs_dim, expected_action_dim, env_id)
    family = env_family(dataset_id)
    metadata: dict[str, Any] = {"dataset_id": dataset_id}
    if family in D4RL_ENV_IDS:
        metadata["env_id"] = D4RL_ENV_IDS[family]
    return OfflineDataset(data, "d4rl", f"d4rl:{dataset_id}", metadata)


# ----------------------------------------------------------------------------- selection, buffer
def select_fraction(dataset: OfflineDataset, fraction: float, seed: int = 0) -> OfflineDataset:
    """Keep a random ``fraction`` of the episodes (whole episodes, chosen by ``seed``).

    ``round(fraction * E)`` episodes are drawn without replacement (at least one) with a
    ``torch.Generator`` seeded by ``seed``; their transitions are kept in dataset order. The
    metadata records the fraction, seed and episode counts.

    Examples:
        >>> ep = torch.arange(10).repeat_interleave(3)  # 10 episodes of 3 steps
        >>> ds = OfflineDataset(_transitions(torch.zeros(30, 1), torch.zeros(30, 1), torch.zeros(30),
        ...     torch.zeros(30, 1), torch.zeros(30), torch.zeros(30), ep), "hdf5", "toy")
        >>> sub = select_fraction(ds, 0.3, seed=1)
        >>> len(sub), sub.num_episodes, sub.metadata["fraction_episodes"]
        (9, 3, '3/10')
        >>> torch.equal(select_fraction(ds, 0.3, seed=1).data["episode"], sub.data["episode"])
        True
    """
    fraction = float(fraction)
    if not (0.0 < fraction <= 1.0):
        raise ValueError(f"dataset.fraction must be in (0, 1], got {fraction}.")
    if fraction == 1.0:
        return dataset
    episodes = torch.unique(dataset.data["episode"])
    total = episodes.numel()
    count = max(1, int(round(fraction * total)))
    generator = torch.Generator().manual_seed(int(seed))
    chosen = episodes[torch.randperm(total, generator=generator)[:count]]
    mask = torch.isin(dataset.data["episode"], chosen)
    metadata = dict(dataset.metadata, fraction=fraction, fraction_seed=int(seed),
                    fraction_episodes=f"{count}/{total}")
    return OfflineDataset(dataset.data[mask], dataset.source, dataset.name, metadata)


def make_replay_buffer(
    dataset: OfflineDataset | TensorDict,
    batch_size: int,
    *,
    device: str | torch.device = "cpu",
    prefetch: int | None = None,
):
    """A :class:`~torchrl.data.TensorDictReplayBuffer` on a ``LazyTensorStorage`` holding every
    transition, sampled uniformly with replacement (``RandomSampler``, torch's global RNG).

    Examples:
        >>> ep = torch.arange(4).repeat_interleave(5)
        >>> td = _transitions(torch.randn(20, 3), torch.rand(20, 2), torch.randn(20), torch.randn(20, 3),
        ...                   torch.zeros(20), torch.zeros(20), ep)
        >>> rb = make_replay_buffer(td, batch_size=8)
        >>> len(rb), rb.sample().batch_size
        (20, torch.Size([8]))
    """
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.data.replay_buffers.samplers import RandomSampler

    data = dataset.data if isinstance(dataset, OfflineDataset) else dataset
    n = int(data.batch_size[0])
    if n == 0:
        raise DatasetError("Cannot build a replay buffer from an empty dataset.")
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(n, device=device),
        sampler=RandomSampler(),
        batch_size=int(batch_size),
        prefetch=prefetch,
    )
    rb.extend(data)
    return rb


def load_dataset(
    source: str,
    *,
    path: str | None = None,
    dataset_id: str | None = None,
    root: str | None = None,
    download: bool = False,
    fraction: float = 1.0,
    fraction_seed: int = 0,
    expected_obs_dim: int | None = None,
    expected_action_dim: int | None = None,
    env_id: str | None = None,
    terminate_on_end: bool = False,
    max_episode_steps: int | None = None,
) -> OfflineDataset:
    """Load ``source`` (``"hdf5"`` needs ``path``; ``"minari"`` / ``"d4rl"`` need ``dataset_id``),
    check it against the env's sizes and keep ``fraction`` of its episodes."""
    checks = dict(expected_obs_dim=expected_obs_dim, expected_action_dim=expected_action_dim, env_id=env_id)
    if source == "hdf5":
        if not path:
            raise ValueError("dataset.source=hdf5 needs dataset.path (a D4RL-format .hdf5 file).")
        ds = read_d4rl_hdf5(path, terminate_on_end=terminate_on_end, max_episode_steps=max_episode_steps, **checks)
    elif source == "minari":
        if not dataset_id:
            raise ValueError("dataset.source=minari needs dataset.dataset_id (e.g. mujoco/halfcheetah/medium-v0).")
        ds = load_minari(dataset_id, root=root, download=download, **checks)
    elif source == "d4rl":
        if not dataset_id:
            raise ValueError("dataset.source=d4rl needs dataset.dataset_id (e.g. halfcheetah-medium-v2).")
        ds = load_d4rl(dataset_id, root=root, **checks)
    else:
        raise ValueError(f"Unknown dataset.source {source!r}; accepted: 'hdf5', 'minari', 'd4rl'.")
    return select_fraction(ds, fraction, fraction_seed)


# ----------------------------------------------------------------------------- writing
def write_d4rl_hdf5(
    path: str | os.PathLike,
    *,
    observations,
    actions,
    rewards,
    terminals,
    timeouts,
    next_observations=None,
    metadata: Mapping[str, Any] | None = None,
) -> Path:
    """Write a D4RL-format ``.hdf5`` file (fields as in D4RL, ``metadata/<key>`` scalars/strings).

    Every per-row field must have the same length; values must be finite. Written to a temporary
    file first and moved into place, so a crash never leaves a half-written dataset.

    Examples:
        >>> import tempfile
        >>> p = write_d4rl_hdf5(f"{tempfile.mkdtemp()}/d.hdf5", observations=np.zeros((3, 2)),
        ...     actions=np.zeros((3, 1)), rewards=np.ones(3), terminals=np.zeros(3, bool),
        ...     timeouts=np.array([0, 0, 1], bool), next_observations=np.ones((3, 2)),
        ...     metadata={"env_id": "Foo-v0", "policy_return": 1.5})
        >>> ds = read_d4rl_hdf5(p, terminate_on_end=True)
        >>> len(ds), ds.metadata["env_id"], ds.metadata["policy_return"]
        (3, 'Foo-v0', 1.5)
    """
    import h5py

    path = Path(path).expanduser()
    fields = {
        "observations": np.asarray(observations, dtype=np.float32),
        "actions": np.asarray(actions, dtype=np.float32),
        "rewards": np.asarray(rewards, dtype=np.float32).reshape(-1),
        "terminals": np.asarray(terminals, dtype=bool).reshape(-1),
        "timeouts": np.asarray(timeouts, dtype=bool).reshape(-1),
    }
    if next_observations is not None:
        fields["next_observations"] = np.asarray(next_observations, dtype=np.float32)
    n = fields["observations"].shape[0]
    for key, value in fields.items():
        if value.shape[0] != n:
            raise DatasetError(f"{path}: field {key!r} has {value.shape[0]} rows, observations {n} (length mismatch).")
        _check_finite(str(path), key, value)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    with h5py.File(tmp, "w") as f:
        for key, value in fields.items():
            f.create_dataset(key, data=value, compression="gzip", compression_opts=1)
        group = f.create_group("metadata")
        for key, value in (metadata or {}).items():
            if value is None:
                continue
            group[key] = value if not isinstance(value, (list, tuple)) else np.asarray(value)
    os.replace(tmp, path)
    return path


def write_minari(
    dataset_id: str,
    episodes,
    *,
    env_id: str | None = None,
    observation_space=None,
    action_space=None,
    ref_min_score: float | None = None,
    ref_max_score: float | None = None,
    algorithm_name: str | None = None,
    description: str | None = None,
    root: str | os.PathLike | None = None,
):
    """Write episodes (``observations (T+1, obs)``, ``actions``, ``rewards``, ``terminations``,
    ``truncations``) as a local Minari dataset with ``minari.create_dataset_from_buffers``.

    ``root`` sets the Minari store for this call (``$MINARI_DATASETS_PATH`` otherwise). With both
    reference scores given, Minari runs no extra rollouts.
    """
    try:
        import minari
        from minari.data_collector import EpisodeBuffer
    except ImportError as err:
        raise ImportError("Writing Minari datasets needs minari[create]: pip install 'minari[create]'.") from err
    buffers = []
    for i, ep in enumerate(episodes):
        buffers.append(EpisodeBuffer(
            id=i,
            observations=np.asarray(ep["observations"], dtype=np.float32),
            actions=np.asarray(ep["actions"], dtype=np.float32),
            rewards=np.asarray(ep["rewards"], dtype=np.float64),
            terminations=np.asarray(ep["terminations"], dtype=bool),
            truncations=np.asarray(ep["truncations"], dtype=bool),
            infos={},
        ))
    old = os.environ.get("MINARI_DATASETS_PATH")
    if root is not None:
        os.environ["MINARI_DATASETS_PATH"] = str(Path(root).expanduser())
    try:
        dataset = minari.create_dataset_from_buffers(
            dataset_id,
            buffers,
            env=env_id,
            observation_space=observation_space,
            action_space=action_space,
            ref_min_score=ref_min_score,
            ref_max_score=ref_max_score,
            algorithm_name=algorithm_name,
            description=description,
        )
        meta = dataset.storage.metadata
        if ref_min_score is not None and ref_max_score is not None and "ref_max_score" not in meta:
            # minari stores reference scores only for datasets with an env spec
            dataset.storage.update_metadata({"ref_min_score": float(ref_min_score),
                                             "ref_max_score": float(ref_max_score)})
        return dataset
    finally:
        if root is not None:
            if old is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = old
