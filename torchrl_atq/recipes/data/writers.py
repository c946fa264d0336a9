"""Writers of offline datasets (used by ``sota_scripts/make_dataset.py``): D4RL-format ``.hdf5``
files and local Minari datasets, both readable by :mod:`torchrl_atq.recipes.data.readers`.

Examples:
    >>> import tempfile, numpy as np
    >>> from torchrl_atq.recipes.data.readers import read_d4rl_hdf5
    >>> p = write_d4rl_hdf5(f"{tempfile.mkdtemp()}/d.hdf5", observations=np.zeros((4, 2)),
    ...     actions=np.zeros((4, 1)), rewards=np.ones(4), terminals=np.zeros(4, bool),
    ...     timeouts=np.array([0, 0, 0, 1], bool), next_observations=np.ones((4, 2)),
    ...     metadata={"env_id": "Foo-v0", "policy_return": 1.5})
    >>> ds = read_d4rl_hdf5(p)
    >>> len(ds), ds.metadata["env_id"], ds.metadata["policy_return"]
    (3, 'Foo-v0', 1.5)
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_atq.recipes.data.transitions import DatasetError, check_finite
from torchrl_atq.recipes.run.resources import is_no_space, no_space_error, require_space

__all__ = ["write_d4rl_hdf5", "write_minari"]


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
    file first and moved into place, so a crash never leaves a half-written dataset. A file that may
    not fit on its filesystem (its uncompressed size), or a write that fails on a full disk, raises
    :class:`~torchrl_atq.recipes.run.resources.NoSpaceError` and leaves nothing behind.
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
        check_finite(str(path), key, value)
    path.parent.mkdir(parents=True, exist_ok=True)
    after = f"Nothing was written to {path}. Free space there, then run the same command again."
    # an upper bound (gzip at level 1 shrinks float data little): refused before anything is written
    require_space(path.parent, sum(v.nbytes for v in fields.values()), what=f"{path.name} (uncompressed)", after=after)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with h5py.File(tmp, "w") as f:
            for key, value in fields.items():
                f.create_dataset(key, data=value, compression="gzip", compression_opts=1)
            group = f.create_group("metadata")
            for key, value in (metadata or {}).items():
                if value is None:
                    continue
                group[key] = value if not isinstance(value, (list, tuple)) else np.asarray(value)
    except (OSError, RuntimeError) as err:  # a full disk (another writer): no half-written file is left
        tmp.unlink(missing_ok=True)
        if is_no_space(err):
            raise no_space_error(path.parent, path.name, err, after=after) from None
        raise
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
        buffers.append(
            EpisodeBuffer(
                id=i,
                observations=np.asarray(ep["observations"], dtype=np.float32),
                actions=np.asarray(ep["actions"], dtype=np.float32),
                rewards=np.asarray(ep["rewards"], dtype=np.float64),
                terminations=np.asarray(ep["terminations"], dtype=bool),
                truncations=np.asarray(ep["truncations"], dtype=bool),
                infos={},
            )
        )
    old = os.environ.get("MINARI_DATASETS_PATH")
    if root is not None:
        os.environ["MINARI_DATASETS_PATH"] = str(Path(root).expanduser())
    store = Path(os.environ.get("MINARI_DATASETS_PATH") or Path.home() / ".minari" / "datasets")
    after = f"Nothing of {dataset_id} was kept. Free space there, then run the same command again."
    needed = sum(b.observations.nbytes + b.actions.nbytes + b.rewards.nbytes + 2 * len(b.rewards) for b in buffers)
    try:
        store.mkdir(parents=True, exist_ok=True)
        require_space(store, needed, what=f"the Minari dataset {dataset_id}", after=after)
        try:
            dataset = _create_minari(
                minari,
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
        except (OSError, RuntimeError) as err:  # a full disk (another writer): the partial dataset is deleted
            if not is_no_space(err):
                raise
            try:
                minari.delete_dataset(dataset_id)
            except Exception:  # noqa: BLE001 - nothing (or not all) of it was registered
                pass
            raise no_space_error(store, f"the Minari dataset {dataset_id}", err, after=after) from None
        return dataset
    finally:
        if root is not None:
            if old is None:
                os.environ.pop("MINARI_DATASETS_PATH", None)
            else:
                os.environ["MINARI_DATASETS_PATH"] = old


def _create_minari(minari, dataset_id, buffers, **kwargs):
    """``minari.create_dataset_from_buffers``, with the reference scores stored where Minari does not."""
    ref_min_score, ref_max_score = kwargs.get("ref_min_score"), kwargs.get("ref_max_score")
    dataset = minari.create_dataset_from_buffers(dataset_id, buffers, **kwargs)
    meta = dataset.storage.metadata
    if ref_min_score is not None and ref_max_score is not None and "ref_max_score" not in meta:
        # minari stores reference scores only for datasets with an env spec
        dataset.storage.update_metadata({"ref_min_score": float(ref_min_score), "ref_max_score": float(ref_max_score)})
    return dataset
