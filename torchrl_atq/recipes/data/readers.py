"""Readers of offline datasets: each returns an :class:`~torchrl_atq.recipes.data.transitions.OfflineDataset`.

* :func:`read_d4rl_hdf5` -- a local D4RL-format ``.hdf5`` file read with h5py, with the rows,
  rewards and terminals of ``d4rl.qlearning_dataset``: the last row is dropped, rows with
  ``timeouts`` are skipped, ``terminated`` is ``terminals``.
* :func:`load_minari` -- a Minari dataset from the local Minari store, read with
  ``minari.load_dataset`` (TorchRL 0.14.1's ``MinariExperienceReplay`` returns all-zero data, so it
  is not used).
* :func:`load_d4rl` -- a D4RL id through TorchRL's ``D4RLExperienceReplay`` (downloads; needs a
  network), with its zero next-observations on timeouts removed.
* :func:`load_dataset` -- one of the three by name (:data:`SOURCES`).

A file that cannot be read (missing field, length or size mismatch, NaN/inf, a damaged HDF5
file) raises :class:`~torchrl_atq.recipes.data.transitions.DatasetError` naming the file and what was wrong.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict

from torchrl_atq.recipes.data.scores import D4RL_ENV_IDS, env_family
from torchrl_atq.recipes.data.transitions import (
    DatasetError,
    DatasetNotFoundError,
    OfflineDataset,
    as_matrix,
    as_vector,
    check_finite,
    check_sizes,
    make_transitions,
)

__all__ = ["SOURCES", "load_d4rl", "load_dataset", "load_minari", "read_d4rl_hdf5", "transitions_from_episodes"]

#: the accepted ``dataset.source`` values
SOURCES = ("hdf5", "minari", "d4rl")

_REQUIRED = ("observations", "actions", "rewards", "terminals")
#: what h5py (and Minari through it) raises on a damaged file
_READ_ERRORS = (OSError, RuntimeError, KeyError, ValueError, TypeError)


@contextmanager
def _reading(name: str, problem: str, advice: str):
    """Turn an error of a damaged file into a :class:`DatasetError` naming the file and the part
    being read (set ``state["what"]`` before each read)."""
    state = {"what": "the file"}
    try:
        yield state
    except (DatasetError, FileNotFoundError):
        raise
    except _READ_ERRORS as err:
        raise DatasetError(
            f"{name}: {problem}: could not read {state['what']} ({type(err).__name__}: {err}). {advice}"
        ) from None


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


def _read_hdf5_fields(path: Path, name: str, use_next_observations: bool) -> tuple[dict, dict]:
    """The D4RL fields (numpy arrays) and the metadata of an HDF5 file."""
    try:
        import h5py
    except ImportError as err:  # pragma: no cover - h5py is in the [offline] extra
        raise ImportError("Reading .hdf5 datasets needs h5py: pip install 'torchrl-atq[offline]'.") from err
    advice = "The file is damaged or not in HDF5 format: make it again (sota_scripts/make_dataset.py) or copy it again."
    with _reading(name, "not a readable HDF5 file", advice) as state:
        state["what"] = "the file header"
        with h5py.File(path, "r") as f:
            state["what"] = "the list of fields"
            keys = set(f.keys())
            for key in _REQUIRED:
                if key not in keys:
                    raise DatasetError(
                        f"{name}: missing field {key!r} (the file has {sorted(keys)}); a D4RL-format file needs "
                        "observations, actions, rewards, terminals (timeouts, next_observations optional)."
                    )
            optional = ("timeouts", "next_observations") if use_next_observations else ("timeouts",)
            fields = {}
            for key in (*_REQUIRED, *optional):
                if key in keys:
                    state["what"] = f"field {key!r}"
                    fields[key] = np.asarray(f[key][()])
            state["what"] = "the metadata"
            metadata = _read_metadata(f)
    return fields, metadata


def _d4rl_timeouts(term: np.ndarray, limit: int, terminate_on_end: bool) -> np.ndarray:
    """The rows where ``d4rl.qlearning_dataset``'s step counter reaches ``limit - 1`` in a file
    without ``timeouts`` (its quirk included: after a kept terminal row it restarts at 1, not 0)."""
    tout = np.zeros(term.shape[0], bool)
    step = 0
    for i in range(term.shape[0]):
        tout[i] = step == limit - 1
        if tout[i] and not terminate_on_end:
            step = 0
        else:
            step = (0 if (term[i] or tout[i]) else step) + 1
    return tout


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
    ``metadata/*``. The rows kept, their actions, rewards and ``terminated`` flags are those of
    ``d4rl.qlearning_dataset``:

    * its loop runs over ``i < N - 1``: the last row is always dropped;
    * row ``i`` gives ``(s_i, a_i, r_i, s'_i, terminated = terminals[i])``;
    * rows with ``timeouts[i]`` are skipped (unless ``terminate_on_end``; they are then kept with
      ``truncated=True``); a file without ``timeouts`` gets them the way d4rl makes them, from
      ``max_episode_steps``, else no row is a timeout;
    * ``s'_i`` is ``observations[i + 1]`` as in d4rl; a file with ``next_observations`` gives
      ``s'_i`` from that field instead (when ``use_next_observations``), which differs from d4rl's
      only on terminal rows (where d4rl takes the next episode's first observation; a terminal
      transition does not bootstrap, so the TD targets are the same);
    * episode ids increase after each row with ``terminals`` or ``timeouts``.

    Args:
        path: the ``.hdf5`` file.
        expected_obs_dim, expected_action_dim: the environment's sizes; a dataset that differs is
            an error (e.g. a -v2 file with a different observation layout).
        env_id: the environment's id, only for error messages.
        terminate_on_end: keep the timeout rows (d4rl's argument of the same name).
        use_next_observations: take ``s'`` from the file's ``next_observations`` when present.
        max_episode_steps: the env's time limit, for files without ``timeouts`` (d4rl reads it
            from the env).

    Raises:
        FileNotFoundError: no such file. DatasetError: missing field, length or size mismatch,
        NaN/inf, a file h5py cannot read (damaged or not HDF5).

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
    path = Path(path).expanduser()
    name = str(path)
    if not path.is_file():
        raise DatasetNotFoundError(f"Offline dataset file not found: {name}")
    fields, metadata = _read_hdf5_fields(path, name, use_next_observations)
    obs = fields["observations"]
    if obs.ndim != 2:
        raise DatasetError(f"{name}: field 'observations' must have shape (N, obs_dim), got {obs.shape}.")
    n = obs.shape[0]
    act = as_matrix(name, "actions", fields["actions"], n)
    rew = as_vector(name, "rewards", fields["rewards"], n)
    term = as_vector(name, "terminals", fields["terminals"], n).astype(bool)
    has_timeouts = "timeouts" in fields
    if has_timeouts:
        tout = as_vector(name, "timeouts", fields["timeouts"], n).astype(bool)
    elif max_episode_steps is not None:
        tout = _d4rl_timeouts(term, int(max_episode_steps), terminate_on_end)
    else:
        tout = np.zeros(n, bool)
    next_obs = fields.get("next_observations")
    if next_obs is not None:
        next_obs = as_matrix(name, "next_observations", next_obs, n)
        if next_obs.shape[1] != obs.shape[1]:
            raise DatasetError(
                f"{name}: field 'next_observations' has size {next_obs.shape[1]} but 'observations' has {obs.shape[1]}."
            )
    for key, array in (("observations", obs), ("actions", act), ("rewards", rew), ("next_observations", next_obs)):
        if array is not None:
            check_finite(name, key, array)
    check_sizes(name, obs.shape[1], act.shape[1], expected_obs_dim, expected_action_dim, env_id)
    if n == 0:
        raise DatasetError(f"{name}: field 'observations' is empty.")

    ends = term | tout
    episode = np.concatenate([[0], np.cumsum(ends[:-1])]).astype(np.int64)
    if next_obs is None:
        next_obs = np.concatenate([obs[1:], obs[-1:]], 0)  # the last row is dropped below
    keep = np.ones(n, bool)
    keep[-1] = False  # d4rl's loop stops at N - 2
    if not terminate_on_end:
        keep &= ~tout
    idx = np.nonzero(keep)[0]
    if idx.size == 0:
        raise DatasetError(f"{name}: no usable transition (every row but the last ends in a timeout, or a single row).")
    truncated = tout[idx] & ~term[idx]
    data = make_transitions(obs[idx], act[idx], rew[idx], next_obs[idx], term[idx], truncated, episode[idx])
    metadata.setdefault("num_rows", int(n))
    metadata["has_timeouts"] = has_timeouts
    return OfflineDataset(data, "hdf5", name, metadata)


# ----------------------------------------------------------------------------- minari
def transitions_from_episodes(episodes, name: str = "episodes") -> TensorDict:
    """Transitions from Minari-style episodes (``observations`` has one more row than ``actions``).

    Each episode needs ``observations (T+1, obs)``, ``actions (T, act)``, ``rewards (T,)``,
    ``terminations (T,)`` and ``truncations (T,)`` (as attributes or mapping keys). Truncated steps
    keep their real next observation (``truncated=True``, ``terminated=False``).

    Examples:
        >>> ep = {"observations": np.zeros((4, 2)), "actions": np.zeros((3, 1)), "rewards": np.ones(3),
        ...       "terminations": np.array([0, 0, 1]), "truncations": np.zeros(3)}
        >>> td = transitions_from_episodes([ep, ep])
        >>> td.batch_size, td["episode"].tolist()
        (torch.Size([6]), [0, 0, 0, 1, 1, 1])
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
            raise DatasetError(
                f"{label} field 'observations' must have shape (T+1, obs) with T={t} actions, "
                f"got {obs.shape} (length mismatch)."
            )
        act = as_matrix(label, "actions", act, t)
        rew = as_vector(label, "rewards", get("rewards"), t)
        term = as_vector(label, "terminations", get("terminations"), t).astype(bool)
        trunc = as_vector(label, "truncations", get("truncations"), t).astype(bool)
        for key, array in (("observations", obs), ("actions", act), ("rewards", rew)):
            check_finite(label, key, array)
        if t == 0:
            continue
        parts.append(make_transitions(obs[:-1], act, rew, obs[1:], term, trunc & ~term, np.full(t, ep_id)))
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
            raise DatasetNotFoundError(f"Minari dataset {dataset_id!r} not found under {root} (no {data_path}).")
        name = str(data_path)
    else:
        name = f"minari:{dataset_id}"
    advice = "Make the dataset again (sota_scripts/make_dataset.py --minari-id) or fetch it again."
    with _reading(name, "Minari cannot read this dataset", advice) as state:
        if root is not None:
            dataset = MinariDataset(str(data_path))
        else:
            try:
                dataset = minari.load_dataset(dataset_id, download=download)
            except FileNotFoundError as err:
                raise DatasetNotFoundError(
                    f"Minari dataset {dataset_id!r} is not in the local Minari store ({err}). Create it with "
                    "sota_scripts/make_dataset.py --minari-id, or set dataset.download=true (online)."
                ) from err
        state["what"] = "its episodes"
        data = transitions_from_episodes(dataset.iterate_episodes(), name)
        state["what"] = "its metadata"
        meta = dict(dataset.storage.metadata)
        spec = dataset.env_spec
    metadata = {
        k: _decode(meta[k])
        for k in (
            "dataset_id",
            "total_steps",
            "total_episodes",
            "ref_min_score",
            "ref_max_score",
            "algorithm_name",
            "description",
            "policy_return",
        )
        if k in meta
    }
    if spec is not None:
        metadata["env_id"] = spec.id
    obs_dim, act_dim = int(data["observation"].shape[-1]), int(data["action"].shape[-1])
    check_sizes(name, obs_dim, act_dim, expected_obs_dim, expected_action_dim, env_id)
    return OfflineDataset(data, "minari", name, metadata)


# ----------------------------------------------------------------------------- d4rl through torchrl
def _clean_torchrl_d4rl(td: TensorDict, name: str) -> TensorDict:
    """D4RLExperienceReplay's data in this module's layout: rows with a timeout dropped (TorchRL
    writes zero next observations there; ``d4rl.qlearning_dataset`` skips them, terminal or not),
    episode ids from the done flags. TorchRL has already dropped the file's last row, as d4rl does."""
    term = td["next", "terminated"].reshape(-1).bool()
    trunc = td.get(("next", "truncated"), torch.zeros_like(term)).reshape(-1).bool()
    ends = term | trunc
    episode = torch.cat([torch.zeros(1, dtype=torch.int64), ends[:-1].long().cumsum(0)])
    keep = ~trunc
    n = int(keep.sum())
    if n == 0:
        raise DatasetError(f"{name}: no usable transition after dropping timeouts.")
    obs = td["observation"][keep]
    act = td["action"][keep]
    for key, x in (
        ("observation", obs),
        ("action", act),
        (("next", "observation"), td["next", "observation"][keep]),
        (("next", "reward"), td["next", "reward"][keep]),
    ):
        check_finite(name, str(key), x.numpy())
    return make_transitions(
        obs,
        act,
        td["next", "reward"][keep],
        td["next", "observation"][keep],
        term[keep],
        torch.zeros(n, dtype=torch.bool),
        episode[keep],
    )


def _network_errors() -> tuple[type[BaseException], ...]:
    import http.client
    import socket
    import urllib.error

    return urllib.error.URLError, http.client.HTTPException, ConnectionError, TimeoutError, socket.gaierror


def load_d4rl(
    dataset_id: str,
    *,
    root: str | os.PathLike | None = None,
    expected_obs_dim: int | None = None,
    expected_action_dim: int | None = None,
    env_id: str | None = None,
) -> OfflineDataset:
    """A D4RL dataset by id (e.g. ``"halfcheetah-medium-v2"``) through TorchRL's
    ``D4RLExperienceReplay`` (``direct_download=True``: it downloads the file into ``root``, TorchRL's
    cache by default, unless it is there already; needs a network).

    TorchRL sets the next observation to zeros wherever ``done`` (timeouts included); the timeout
    rows are dropped here, as ``d4rl.qlearning_dataset`` does.

    Raises:
        DatasetError: an id TorchRL does not know, or a download that failed (no network): the
        message points to ``dataset.source=hdf5`` and ``sota_scripts/make_dataset.py``.
    """
    from torchrl.data.datasets import D4RLExperienceReplay
    from torchrl.data.datasets.d4rl_infos import D4RL_DATASETS

    name = f"d4rl:{dataset_id}"
    if dataset_id not in D4RL_DATASETS:
        import difflib

        close = difflib.get_close_matches(dataset_id, list(D4RL_DATASETS), n=4)
        raise DatasetError(
            f"{name}: not a D4RL dataset id TorchRL knows; close ones: {close or sorted(D4RL_DATASETS)[:6]}."
        )
    try:
        rb = D4RLExperienceReplay(
            dataset_id, batch_size=1, direct_download=True, download=True, root=None if root is None else str(root)
        )
    except _network_errors() as err:
        reason = getattr(err, "reason", None) or err
        raise DatasetError(
            f"{name}: dataset.source=d4rl downloads the dataset (TorchRL's D4RLExperienceReplay, from "
            f"{D4RL_DATASETS[dataset_id]}) and the download failed: {type(err).__name__}: {reason}. Without a "
            "network, read a local D4RL-format file instead: dataset.source=hdf5 dataset.path=<file.hdf5> (a D4RL "
            "file copied to this machine, or one made here with sota_scripts/make_dataset.py; see the README, "
            "'Making datasets without internet')."
        ) from None
    data = _clean_torchrl_d4rl(rb[:], name)
    obs_dim, act_dim = int(data["observation"].shape[-1]), int(data["action"].shape[-1])
    check_sizes(name, obs_dim, act_dim, expected_obs_dim, expected_action_dim, env_id)
    family = env_family(dataset_id)
    metadata: dict[str, Any] = {"dataset_id": dataset_id}
    if family in D4RL_ENV_IDS:
        metadata["env_id"] = D4RL_ENV_IDS[family]
    return OfflineDataset(data, "d4rl", name, metadata)


# ----------------------------------------------------------------------------- by source
def load_dataset(
    source: str,
    *,
    path: str | None = None,
    dataset_id: str | None = None,
    root: str | None = None,
    download: bool = False,
    expected_obs_dim: int | None = None,
    expected_action_dim: int | None = None,
    env_id: str | None = None,
    terminate_on_end: bool = False,
    max_episode_steps: int | None = None,
) -> OfflineDataset:
    """Read ``source`` (``"hdf5"`` needs ``path``; ``"minari"`` / ``"d4rl"`` need ``dataset_id``),
    checked against the env's sizes.

    Examples:
        >>> load_dataset("csv")
        Traceback (most recent call last):
        ...
        ValueError: Unknown dataset.source 'csv'; accepted: 'hdf5', 'minari', 'd4rl'.
    """
    checks = dict(expected_obs_dim=expected_obs_dim, expected_action_dim=expected_action_dim, env_id=env_id)
    if source == "hdf5":
        if not path:
            raise ValueError("dataset.source=hdf5 needs dataset.path (a D4RL-format .hdf5 file).")
        return read_d4rl_hdf5(path, terminate_on_end=terminate_on_end, max_episode_steps=max_episode_steps, **checks)
    if source == "minari":
        if not dataset_id:
            raise ValueError("dataset.source=minari needs dataset.dataset_id (e.g. mujoco/halfcheetah/medium-v0).")
        return load_minari(dataset_id, root=root, download=download, **checks)
    if source == "d4rl":
        if not dataset_id:
            raise ValueError("dataset.source=d4rl needs dataset.dataset_id (e.g. halfcheetah-medium-v2).")
        return load_d4rl(dataset_id, root=root, **checks)
    raise ValueError(f"Unknown dataset.source {source!r}; accepted: {', '.join(map(repr, SOURCES))}.")
