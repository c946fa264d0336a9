"""Atomic training checkpoints: any objects with a state, replay buffers, RNG states, counters.

A checkpoint is a directory ``<root>/step_<N>/`` holding

* ``state.pt``: ``{name: obj.state_dict()}`` for every object given (modules, optimizers, the
  base-level scheduler, ...) plus ``"rng"`` (python, numpy, torch CPU / CUDA generators) and
  ``"counters"``; loaded with ``torch.load(weights_only=True)`` (no pickled code is executed);
* one sub-directory per replay buffer (``ReplayBuffer.dumps``: storage, writer cursor, sampler);
* ``manifest.json``: format version, the step, the compatibility metadata of the run, the size
  and SHA-256 of ``state.pt``, each buffer's length and the size of each of its files. It is
  written last.

The directory is written under a temporary name, every file and directory in it is flushed to the
disk (``fsync``), and it is renamed when complete; then ``<root>/latest`` is updated the same way.
So a run killed while saving leaves the previous checkpoint intact, and so does a machine that
crashes or loses power: a checkpoint that has its final name has all its bytes on the disk (a
rename without the flush can reach the disk before the data it names). Loading checks the
manifest, the checksum, the buffers' file sizes and the metadata against the current run and
raises :class:`CheckpointError` saying what is wrong.

Examples:
    >>> import tempfile, torch
    >>> root = tempfile.mkdtemp()
    >>> net = torch.nn.Linear(2, 2)
    >>> ckpt = Checkpointer(root, metadata={"env": "Hopper-v5"}, keep=2)
    >>> path = ckpt.save(100, {"net": net}, counters={"frames": 100})
    >>> path.name, find_checkpoint(root) == path
    ('step_000000000100', True)
    >>> net2 = torch.nn.Linear(2, 2)
    >>> counters = ckpt.load(path, {"net": net2})
    >>> counters["frames"], bool((net2.weight == net.weight).all())
    (100, True)
    >>> Checkpointer(root, metadata={"env": "Ant-v5"}).load(path, {"net": net2})
    Traceback (most recent call last):
    ...
    torchrl_atq.recipes.run.checkpoint.CheckpointError: Checkpoint ... does not match this run: env: ...
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import random
import shutil
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrl_atq.recipes.run.resources import is_no_space, no_space_error, require_space

__all__ = [
    "CheckpointError",
    "Checkpointer",
    "find_checkpoint",
    "get_rng_state",
    "set_rng_state",
]

FORMAT = "torchrl-atq-checkpoint"
VERSION = 1
_PREFIX = "step_"


class CheckpointError(RuntimeError):
    """A checkpoint is missing, incomplete, corrupt or made by a different kind of run."""


# ---------------------------------------------------------------------------------------- RNG
def get_rng_state() -> dict:
    """Python, NumPy, torch (CPU and every CUDA device) generator states, as plain types/tensors."""
    np_state = np.random.get_state(legacy=True)
    state = {
        "python": _to_plain(random.getstate()),
        "numpy": {
            "kind": np_state[0],
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "torch": torch.get_rng_state(),
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _to_plain(obj):
    if isinstance(obj, tuple):
        return [_to_plain(o) for o in obj]
    return obj


def set_rng_state(state: Mapping) -> None:
    """Restore what :func:`get_rng_state` returned."""
    py = state["python"]
    random.setstate((py[0], tuple(py[1]), py[2]))
    n = state["numpy"]
    np.random.set_state(
        (n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["cached_gaussian"])
    )
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        cuda_states = state["cuda"]
        if len(cuda_states) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all(cuda_states)


# ---------------------------------------------------------------------------------------- paths
def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _fsync(path: Path) -> None:
    """Flush ``path`` (a file or a directory) to the disk. A file system that cannot flush a
    directory (``EINVAL``; some network file systems) is left as it is: the files are flushed."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    except OSError:
        if path.is_file():
            raise
    finally:
        os.close(fd)


def _fsync_tree(root: Path) -> None:
    """Flush every file under ``root``, then every directory, ``root`` last."""
    paths = sorted(root.rglob("*"))
    for p in paths:
        if p.is_file():
            _fsync(p)
    for d in [p for p in paths if p.is_dir()][::-1] + [root]:
        _fsync(d)


def _file_sizes(root: Path) -> dict[str, int]:
    """``{path relative to root: size in bytes}`` of every file under ``root``."""
    return {str(p.relative_to(root)): p.stat().st_size for p in sorted(root.rglob("*")) if p.is_file()}


#: bytes of a buffer's small files besides its storage (metadata JSON, the writer's and sampler's states)
_BUFFER_METADATA_BYTES = 64 << 10


def _buffer_layout(rb) -> dict[str, int] | None:
    """``{file under the buffer's dump dir: size}`` of the memory-mapped files ``rb.dumps`` writes for
    a TensorDict storage (``storage/<key path>.memmap``, one per leaf, at the storage's full capacity);
    ``None`` for another storage (its files are not known before they are written)."""
    from tensordict import is_tensor_collection

    data = getattr(getattr(rb, "storage", None), "_storage", None)
    if data is None or not is_tensor_collection(data):
        return None
    layout = {}
    for key, leaf in data.items(include_nested=True, leaves_only=True):
        if not isinstance(leaf, torch.Tensor):
            return None
        parts = (key,) if isinstance(key, str) else key
        layout[str(Path("storage", *parts[:-1], parts[-1] + ".memmap"))] = leaf.numel() * leaf.element_size()
    return layout


def _preallocate(root: Path, layout: dict[str, int] | None) -> None:
    """Allocate each file of ``layout`` on the disk under ``root`` before the buffer maps it: the
    mapping's writes then land in allocated blocks, and a full disk raises ``ENOSPC`` here instead of
    a SIGBUS in the middle of a copy. (A copy-on-write filesystem may still need new blocks.)"""
    for rel, size in (layout or {}).items():
        if size <= 0:
            continue
        path = root / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            try:
                os.posix_fallocate(fd, 0, size)
            except (AttributeError, OSError) as err:
                if isinstance(err, OSError) and is_no_space(err):
                    raise
                os.ftruncate(fd, 0)  # no fallocate here: write the zeros (regular writes raise ENOSPC too)
                block = bytes(min(size, 1 << 20))
                left = size
                while left:
                    left -= os.write(fd, block[: min(left, len(block))])
        finally:
            os.close(fd)


def find_checkpoint(path: str | os.PathLike) -> Path:
    """The checkpoint directory that ``path`` designates.

    Accepted: a checkpoint directory (holding ``manifest.json``), a checkpoints root (its
    ``latest``), or a run directory with a ``checkpoints/`` sub-directory.
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise CheckpointError(f"Checkpoint path {str(p)!r} does not exist.")
    if (p / "manifest.json").is_file():
        return p
    for root in (p, p / "checkpoints"):
        latest = root / "latest"
        if latest.is_file():
            target = root / latest.read_text().strip()
            if not (target / "manifest.json").is_file():
                raise CheckpointError(
                    f"{str(latest)!r} points to {str(target)!r}, which is not a complete checkpoint (no manifest.json)."
                )
            return target
        steps = sorted(d for d in root.glob(f"{_PREFIX}*") if (d / "manifest.json").is_file()) if root.is_dir() else []
        if steps:
            return steps[-1]
    raise CheckpointError(
        f"No checkpoint found at {str(p)!r}: expected a checkpoint directory with a manifest.json, a "
        "checkpoints directory with a 'latest' file, or a run directory containing 'checkpoints/'."
    )


def read_manifest(path: str | os.PathLike) -> dict:
    """The manifest of the checkpoint at ``path`` (see :func:`find_checkpoint`), checked."""
    ckpt = find_checkpoint(path)
    try:
        manifest = json.loads((ckpt / "manifest.json").read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise CheckpointError(f"Checkpoint {str(ckpt)!r} has an unreadable manifest.json: {err}.") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        raise CheckpointError(f"{str(ckpt)!r} is not a {FORMAT} checkpoint (bad manifest.json).")
    if manifest.get("version") != VERSION:
        raise CheckpointError(
            f"Checkpoint {str(ckpt)!r} has format version {manifest.get('version')!r}; this code reads "
            f"version {VERSION}."
        )
    manifest["path"] = str(ckpt)
    return manifest


# ---------------------------------------------------------------------------------------- saver
class Checkpointer:
    """Saves and restores training state under ``root``, keeping the ``keep`` newest checkpoints.

    Args:
        root: the checkpoints directory (created if needed).
        metadata: JSON-serialisable facts about the run that a resumed run must share (env,
            network sizes, estimator...). :meth:`load` compares them key by key.
        keep: how many checkpoints to keep (older ones are deleted after a successful save).
        metadata_defaults: the value of a metadata key that checkpoints written before the key existed
            do not record (the online recipe's ``algo.name``: ``"sac"``); such a checkpoint compares as if
            it held that value, where this run records the key.

    Any object with ``state_dict()`` / ``load_state_dict()`` can be stored (modules, optimizers,
    schedulers, loggers); replay buffers go through ``buffers=`` (``dumps`` / ``loads``).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        metadata: Mapping[str, Any] | None = None,
        keep: int = 2,
        *,
        metadata_defaults: Mapping[str, Any] | None = None,
    ) -> None:
        if keep < 1:
            raise ValueError(f"keep must be >= 1, got {keep}.")
        self.root = Path(root)
        self.metadata = dict(metadata or {})
        self.metadata_defaults = dict(metadata_defaults or {})
        self.keep = keep
        json.dumps(self.metadata)  # fail early on a non-serialisable value

    def save(
        self,
        step: int,
        objects: Mapping[str, Any],
        *,
        buffers: Mapping[str, Any] | None = None,
        counters: Mapping[str, Any] | None = None,
    ) -> Path:
        """Write checkpoint ``step`` atomically and return its directory.

        Before anything is written, the space it needs (the serialized state, each buffer's files as
        laid out from the live storage or, where that is unknown, as the last manifest recorded them)
        is checked against the free space of :attr:`root`'s filesystem: if it does not fit,
        :class:`~torchrl_atq.recipes.run.resources.NoSpaceError` is raised and nothing is written. A
        write that fails anyway on a full disk (another writer) removes its temporary directory and
        raises the same error; the previous checkpoint and ``latest`` are left as they were. The
        buffers' memory-mapped files are allocated on the disk (``posix_fallocate``) before they are
        mapped, so a full disk raises there instead of ending the process with SIGBUS.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        name = f"{_PREFIX}{int(step):012d}"
        final = self.root / name
        tmp = self.root / f".tmp-{name}-{os.getpid()}"
        state = {key: obj.state_dict() for key, obj in objects.items()}
        state["rng"] = get_rng_state()
        state["counters"] = dict(counters or {})
        serialized = io.BytesIO()
        torch.save(state, serialized)
        layouts = {key: _buffer_layout(rb) for key, rb in (buffers or {}).items()}
        needed = serialized.tell() + sum(self._buffer_bytes(key, layout) for key, layout in layouts.items())
        require_space(self.root, needed, what=f"the checkpoint at step {int(step)}", after=self._after_no_space())
        try:
            if tmp.exists():
                shutil.rmtree(tmp)
            tmp.mkdir()
            with open(tmp / "state.pt", "wb") as f:  # plain writes: a full disk raises ENOSPC here
                f.write(serialized.getbuffer())
            del serialized
            buffer_lens, buffer_files = {}, {}
            for key, rb in (buffers or {}).items():
                _preallocate(tmp / key, layouts[key])
                rb.dumps(tmp / key)
                buffer_lens[key] = len(rb)
                buffer_files[key] = _file_sizes(tmp / key)
            manifest = {
                "format": FORMAT,
                "version": VERSION,
                "step": int(step),
                "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "metadata": self.metadata,
                "objects": sorted(objects),
                "buffers": buffer_lens,
                "buffer_files": buffer_files,
                "counters": _json_safe(counters or {}),
                "state_bytes": (tmp / "state.pt").stat().st_size,
                "state_sha256": _sha256(tmp / "state.pt"),
            }
            (tmp / "manifest.json").write_text(json.dumps(manifest, indent=1))
            _fsync_tree(tmp)  # every byte on the disk before the rename publishes the checkpoint
        except (OSError, RuntimeError) as err:
            shutil.rmtree(tmp, ignore_errors=True)
            if is_no_space(err):
                raise no_space_error(
                    self.root, f"the checkpoint at step {int(step)}", err, after=self._after_no_space()
                ) from None
            raise
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
        latest_tmp = self.root / f".latest-{os.getpid()}"
        try:
            latest_tmp.write_text(name)
            _fsync(latest_tmp)
        except OSError as err:  # the checkpoint is complete; find_checkpoint falls back to the newest step_*
            latest_tmp.unlink(missing_ok=True)
            if is_no_space(err):
                raise no_space_error(self.root, "the 'latest' file", err, after=self._after_no_space()) from None
            raise
        os.replace(latest_tmp, self.root / "latest")
        _fsync(self.root)  # both renames
        self._prune()
        return final

    def _last_manifest(self) -> dict | None:
        try:
            return read_manifest(self.root)
        except CheckpointError:
            return None

    def _buffer_bytes(self, key: str, layout: dict[str, int] | None) -> int:
        """The bytes buffer ``key`` will take: its files as laid out from the live storage, or (a
        storage of another kind) the sizes the last checkpoint's manifest recorded."""
        if layout is not None:
            return sum(layout.values()) + _BUFFER_METADATA_BYTES
        recorded = ((self._last_manifest() or {}).get("buffer_files") or {}).get(key) or {}
        return sum(recorded.values())

    def _after_no_space(self) -> str:
        last = self._last_manifest()
        if last is None:
            return (
                "Nothing of this checkpoint was written, and the run has no earlier one. Free space on that "
                "filesystem, then launch the same command again with restart=true: the run starts over."
            )
        return (
            f"Nothing of this checkpoint was written; the last checkpoint, {last['path']}, is intact. Free space on "
            "that filesystem, then launch the same command again: the run continues from it."
        )

    def remove_leftovers(self) -> list[tuple[Path, int]]:
        """Remove the temporary checkpoint directories (``.tmp-step_*-<pid>``) and ``latest`` files
        (``.latest-<pid>``) that writers which ended while saving left under :attr:`root`; returns each
        one removed with its size in bytes. Call it only while holding the run dir's lock
        (:func:`~torchrl_atq.recipes.run.relaunch.lock_run_dir`): every writer of a run dir holds it, so
        none of them is alive then."""
        removed = []
        if not self.root.is_dir():
            return removed
        for path in sorted(self.root.glob(f".tmp-{_PREFIX}*")) + sorted(self.root.glob(".latest-*")):
            files = list(path.rglob("*")) if path.is_dir() else [path]
            size = sum(p.stat().st_size for p in files if p.is_file())
            if path.is_dir():
                shutil.rmtree(path, ignore_errors=True)
            else:
                path.unlink(missing_ok=True)
            removed.append((path, size))
        return removed

    def _prune(self) -> None:
        steps = sorted(d for d in self.root.glob(f"{_PREFIX}*") if d.is_dir())
        for old in steps[: -self.keep]:
            shutil.rmtree(old, ignore_errors=True)

    def check_metadata(self, manifest: Mapping) -> None:
        """Raise :class:`CheckpointError` listing every metadata key that differs from this run."""
        # a key an older checkpoint does not record holds the value it had before the key existed
        # a default stands in only for a key this run records (an algorithm's setting added since)
        defaults = {k: v for k, v in self.metadata_defaults.items() if k in self.metadata}
        theirs = {**defaults, **manifest.get("metadata", {})}
        diffs = []
        for key in sorted(set(theirs) | set(self.metadata)):
            a, b = theirs.get(key, "<missing>"), self.metadata.get(key, "<missing>")
            if a != b:
                diffs.append(f"{key}: checkpoint {a!r}, this run {b!r}")
        if diffs:
            raise CheckpointError(
                f"Checkpoint {manifest.get('path')!r} does not match this run: " + "; ".join(diffs) + "."
            )

    def load(
        self,
        path: str | os.PathLike,
        objects: Mapping[str, Any],
        *,
        buffers: Mapping[str, Any] | None = None,
        restore_rng: bool = True,
    ) -> dict:
        """Restore ``objects`` and ``buffers`` in place from the checkpoint at ``path``; return the
        saved counters."""
        manifest = read_manifest(path)
        ckpt = Path(manifest["path"])
        self.check_metadata(manifest)
        state_file = ckpt / "state.pt"
        if not state_file.is_file():
            raise CheckpointError(f"Checkpoint {str(ckpt)!r} has no state.pt.")
        size = state_file.stat().st_size
        if size != manifest.get("state_bytes") or _sha256(state_file) != manifest.get("state_sha256"):
            raise CheckpointError(
                f"Checkpoint file {str(state_file)!r} is corrupt: its size/checksum ({size} bytes) differ "
                f"from the manifest's ({manifest.get('state_bytes')} bytes). Resume from an older "
                "checkpoint (see the directory's step_* folders)."
            )
        try:
            state = torch.load(state_file, map_location="cpu", weights_only=True)
        except Exception as err:
            raise CheckpointError(f"Checkpoint file {str(state_file)!r} cannot be read: {err}") from None
        missing = [k for k in objects if k not in state]
        if missing:
            raise CheckpointError(
                f"Checkpoint {str(ckpt)!r} lacks the states {missing}; it holds {manifest.get('objects')}."
            )
        for key, obj in objects.items():
            try:
                obj.load_state_dict(state[key])
            except Exception as err:
                raise CheckpointError(
                    f"Checkpoint {str(ckpt)!r}: the saved state of {key!r} does not fit this run's "
                    f"{type(obj).__name__}: {err}"
                ) from None
        saved_buffers = manifest.get("buffers", {})
        for key, rb in (buffers or {}).items():
            if key not in saved_buffers or not (ckpt / key).is_dir():
                raise CheckpointError(f"Checkpoint {str(ckpt)!r} has no replay buffer {key!r}.")
            expected = manifest.get("buffer_files", {}).get(key)  # None: written before sizes were recorded
            found = _file_sizes(ckpt / key)
            if expected is not None and found != expected:
                wrong = sorted(f for f in expected.keys() | found.keys() if expected.get(f) != found.get(f))
                detail = ", ".join(
                    f"{f}: {found.get(f, 'missing')} bytes, manifest {expected.get(f, 'none')}" for f in wrong[:3]
                )
                raise CheckpointError(
                    f"Checkpoint {str(ckpt)!r}: replay buffer {key!r} is corrupt ({detail}). Resume from an older "
                    "checkpoint (see the directory's step_* folders)."
                )
            try:
                rb.loads(ckpt / key)
            except Exception as err:
                raise CheckpointError(
                    f"Checkpoint {str(ckpt)!r}: replay buffer {key!r} cannot be loaded: {type(err).__name__}: {err}"
                ) from None
            if len(rb) != saved_buffers[key]:
                raise CheckpointError(
                    f"Checkpoint {str(ckpt)!r}: replay buffer {key!r} holds {len(rb)} items after loading, "
                    f"the manifest says {saved_buffers[key]}: the buffer files are corrupt."
                )
        if restore_rng:
            set_rng_state(state["rng"])
        return dict(state.get("counters", {}))


def _json_safe(d: Mapping) -> dict:
    out = {}
    for k, v in d.items():
        try:
            json.dumps(v)
            out[k] = v
        except TypeError:
            out[k] = repr(v)
    return out
