"""What a run needs from its machine, checked before it is needed: disk for each checkpoint and record,
memory (or disk, or GPU memory) for the replay buffer; and the faults that stop a run cleanly.

A long run meets faults that are nobody's typo: a disk that fills up, an update that diverges, a
replay buffer larger than the machine. Each one stops the run with a :class:`RunFault`: a message a
user can act on, the records left consistent with the last checkpoint, and an exit status of its own
(:data:`EXIT_STATUSES`) that is not the requested stop's 75, so a SLURM or submitit requeue does not
follow it (it would loop on the same full disk or the same divergence).

* :class:`NoSpaceError` (exit status :data:`EXIT_NO_SPACE`, 74, EX_IOERR): a checkpoint or a record
  that does not fit on its filesystem. Checkpoints are checked before they are written
  (:func:`require_space`); a write that fails anyway (another writer filled the disk meanwhile) raises
  it too (:func:`no_space_error`). Freeing space and launching the same command again continues the run.
* :func:`append_line`: one record line (``evaluations.jsonl``, a CSV log row) in one ``write``, cut
  back to the file's previous length if it fails: never a torn line.
* :func:`write_file_atomic`: a whole small file (``summary.json``, ``config.yaml``) through a temporary
  file and a rename: the old one or the new one, never half of one.
* :func:`check_buffer_fits`: ``replay_buffer.size`` times the bytes per transition against the memory
  the run may use (the cgroup limit where one is set, else the available memory; the GPU's free memory
  for a buffer on the GPU; the free disk of ``replay_buffer.scratch_dir`` for memmap storage), before
  anything is written.

Examples:
    >>> import tempfile
    >>> from pathlib import Path
    >>> p = Path(tempfile.mkdtemp()) / "evaluations.jsonl"
    >>> append_line(p, '{"return": 1.0}')
    >>> append_line(p, '{"return": 2.0}\\n')
    >>> p.read_text().splitlines()
    ['{"return": 1.0}', '{"return": 2.0}']
    >>> require_space(p.parent, 1024, what="a test file")  # plenty of room
    >>> require_space(p.parent, 1 << 62, what="a test file")
    Traceback (most recent call last):
    ...
    torchrl_atq.recipes.run.resources.NoSpaceError: No space left ... a test file needs 4.0 EiB, ...
"""

from __future__ import annotations

import errno
import math
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = [
    "EXIT_NO_SPACE",
    "EXIT_STATUSES",
    "NoSpaceError",
    "ResourceError",
    "RunFault",
    "append_line",
    "available_memory",
    "check_buffer_fits",
    "format_bytes",
    "free_bytes",
    "is_no_space",
    "no_space_error",
    "require_space",
    "transition_bytes",
    "write_file_atomic",
]

#: exit status of a run stopped because its checkpoint or a record did not fit on the disk (EX_IOERR)
EXIT_NO_SPACE = 74
#: every exit status a recipe run ends with, and what it means (docs/online.md, "Faults")
EXIT_STATUSES = {
    0: "finished (or already finished)",
    2: "refused: a wrong setting, dataset or checkpoint, a run dir that cannot be continued, a buffer that cannot fit",
    65: "stopped: a non-finite loss, gradient norm, action or return (EX_DATAERR)",
    EXIT_NO_SPACE: "stopped: no space left for a checkpoint or a record (EX_IOERR)",
    75: "stopped on request (SIGTERM, the preemption signal, Ctrl-C) with a checkpoint (EX_TEMPFAIL)",
}
#: bytes kept free beyond a checkpoint's own size (the manifest, the ``latest`` file, the logs meanwhile)
MARGIN_BYTES = 1 << 20
_NO_SPACE_ERRNOS = (errno.ENOSPC, getattr(errno, "EDQUOT", errno.ENOSPC))


class RunFault(RuntimeError):
    """A run stopped by a fault (not by a request): the message says what happened and what to do.

    Attributes:
        kind (str): ``"no_space"`` or ``"diverged"``; recorded in ``summary.json`` as ``fault``.
        exit_status (int): the process's exit status (:data:`EXIT_STATUSES`).
    """

    kind = "fault"
    exit_status = 1


class NoSpaceError(RunFault):
    """No space left on a filesystem for a checkpoint or a record; exit status :data:`EXIT_NO_SPACE`.

    Examples:
        >>> err = NoSpaceError("No space left ...")
        >>> err.kind, err.exit_status, isinstance(err, RunFault)
        ('no_space', 74, True)
    """

    kind = "no_space"
    exit_status = EXIT_NO_SPACE


class ResourceError(ValueError):
    """A setting asks for more memory or disk than the machine gives the run (refused before the run
    starts, like a configuration error)."""


def format_bytes(n: float) -> str:
    """``n`` bytes in binary units.

    Examples:
        >>> format_bytes(512), format_bytes(4.4 * 2**20), format_bytes(2.7 * 2**30)
        ('512 B', '4.4 MiB', '2.7 GiB')
    """
    n = float(n)
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"):
        if abs(n) < 1024 or unit == "EiB":
            break
        n /= 1024
    return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"


# ---------------------------------------------------------------------------------------- disk
def _existing(path: str | os.PathLike) -> Path:
    p = Path(path).expanduser().absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def free_bytes(path: str | os.PathLike) -> int:
    """Bytes free for this user on the filesystem of ``path`` (its nearest existing parent)."""
    return int(shutil.disk_usage(_existing(path)).free)


def is_no_space(err: BaseException) -> bool:
    """Whether ``err`` is a full disk or an exceeded quota (``ENOSPC``, ``EDQUOT``), also where a
    library wrapped it in a ``RuntimeError`` whose message says so (``torch.save``'s writer)."""
    if isinstance(err, OSError) and err.errno in _NO_SPACE_ERRNOS:
        return True
    text = str(err)  # h5py's OSError carries no errno; torch.save's writer raises RuntimeError
    return isinstance(err, (OSError, RuntimeError)) and any(
        s in text for s in ("No space left", "Disk quota exceeded", "errno = 28")
    )


def no_space_error(where: str | os.PathLike, what: str, err: BaseException | None = None, **detail) -> NoSpaceError:
    """The :class:`NoSpaceError` of a write of ``what`` into ``where`` that failed (``err``) or would
    not fit; ``detail`` may give ``needed`` (bytes) and ``after`` (what is left intact and how to go on)."""
    free = free_bytes(where)
    needed = detail.get("needed")
    size = f"{what} needs {format_bytes(needed)}, " if needed is not None else f"writing {what} failed ({err}); "
    after = detail.get("after") or "Free space there, then launch the same command again: the run continues."
    return NoSpaceError(f"No space left in {str(where)!r}: {size}{format_bytes(free)} are free there. {after}")


def require_space(where: str | os.PathLike, needed: int, *, what: str, after: str | None = None) -> None:
    """Raise :class:`NoSpaceError` if ``needed`` bytes (plus a margin of :data:`MARGIN_BYTES`) are not
    free on the filesystem of ``where``."""
    if free_bytes(where) < int(needed) + MARGIN_BYTES:
        raise no_space_error(where, what, needed=int(needed), after=after)


def append_line(path: str | os.PathLike, line: str) -> None:
    """Append ``line`` (a newline is added if missing) to ``path`` in one ``write``; if it fails, the
    file is cut back to its previous length (no torn line) and a full disk raises :class:`NoSpaceError`.
    """
    data = (line if line.endswith("\n") else line + "\n").encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        start = os.fstat(fd).st_size
        try:
            written = os.write(fd, data)
            if written != len(data):  # a short write: the disk filled up during it
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        except OSError as err:
            os.ftruncate(fd, start)
            if is_no_space(err):
                raise no_space_error(Path(path).parent, f"a line of {Path(path).name}", err) from None
            raise
    finally:
        os.close(fd)


def write_file_atomic(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` through ``<path>.tmp-<pid>`` and a rename: a reader sees the old file
    or the new one. A full disk raises :class:`NoSpaceError` and leaves the old file as it was."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        if is_no_space(err):
            raise no_space_error(path.parent, path.name, err) from None
        raise


# ---------------------------------------------------------------------------------------- memory
def _read_int(path: str) -> int | None:
    try:
        text = Path(path).read_text().strip()
    except OSError:
        return None
    if not text.isdigit():  # cgroup v2's "max": no limit
        return None
    return int(text)


def available_memory(cgroup_root: str | os.PathLike = "/sys/fs/cgroup", meminfo: str = "/proc/meminfo"):
    """``(bytes, where from)``: the memory this process may still use. The cgroup's limit less its
    usage where a limit is set (SLURM's ``--mem``; cgroup v2 ``memory.max``, v1
    ``memory.limit_in_bytes``), else (or if lower) ``MemAvailable`` from ``/proc/meminfo``;
    ``(None, ...)`` where neither can be read."""
    root = Path(cgroup_root)
    found = []
    for limit_file, usage_file in (
        ("memory.max", "memory.current"),
        ("memory.limit_in_bytes", "memory.usage_in_bytes"),
    ):
        limit = _read_int(str(root / limit_file))
        if limit is not None and limit < 1 << 60:  # v1 writes a huge number for "no limit"
            usage = _read_int(str(root / usage_file)) or 0
            found.append((max(limit - usage, 0), f"the cgroup limit {format_bytes(limit)} less its usage"))
            break
    try:
        for ln in Path(meminfo).read_text().splitlines():
            if ln.startswith("MemAvailable:"):
                found.append((int(ln.split()[1]) * 1024, "MemAvailable in /proc/meminfo"))
    except (OSError, ValueError, IndexError):
        pass
    if not found:
        return None, "unknown"
    return min(found, key=lambda f: f[0])


#: the entries of a transition that the online recipe's SAC-family losses store (with the storage's index)
STORED_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)


def transition_bytes(row, keys=STORED_KEYS) -> int:
    """Bytes one transition takes in a replay buffer: the ``keys`` of ``row`` (a TensorDict of one
    transition, e.g. ``env.fake_tensordict()``) that it has, plus the 8-byte index TorchRL's storage
    keeps per item.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> row = TensorDict({"observation": torch.zeros(3), "action": torch.zeros(1),
        ...     ("next", "reward"): torch.zeros(1), ("next", "done"): torch.zeros(1, dtype=torch.bool)}, [])
        >>> transition_bytes(row)  # 3*4 + 4 + 4 + 1 + 8
        29
    """
    total = 8
    present = set(row.keys(True, True))
    for key in keys:
        if key in present:
            value = row.get(key)
            total += value.numel() * value.element_size()
    return total


def check_buffer_fits(
    rb_cfg: Mapping[str, Any],
    per_transition: int,
    device: Any = "cpu",
    *,
    filled: int | None = None,
    memory=None,
    disk_free=None,
) -> int:
    """Refuse (:class:`ResourceError`, naming both numbers and the setting to change) a replay buffer
    of ``rb_cfg.size`` transitions of ``per_transition`` bytes that the run cannot hold: for
    ``storage: memmap`` against the free disk of ``scratch_dir`` (the system's temporary directory when
    unset), for a buffer on a CUDA device against its free memory, else against
    :func:`available_memory`. ``filled`` (``collector.total_frames``) bounds the transitions the run
    will store: the pages of a CPU tensor or memmap storage are only taken as they are filled, while
    a CUDA storage takes its whole capacity at once. Returns the bytes the buffer will take.
    ``memory`` / ``disk_free`` replace the measured numbers (tests).

    Examples:
        >>> check_buffer_fits({"size": 1000, "storage": "tensor"}, 100, memory=(10**6, "test"))
        100000
        >>> check_buffer_fits({"size": 10**9, "storage": "tensor"}, 100, memory=(10**6, "test"))
        Traceback (most recent call last):
        ...
        torchrl_atq.recipes.run.resources.ResourceError: replay_buffer.size=1000000000 ... more than the 976.6 KiB ...
    """
    import tempfile

    import torch

    size, storage = int(rb_cfg["size"]), rb_cfg.get("storage", "tensor")
    device = torch.device(device)
    stored = size if filled is None or (device.type == "cuda" and storage != "memmap") else min(size, int(filled))
    needed = stored * int(per_transition)
    what = f"replay_buffer.size={size} transitions"
    if stored < size:
        what += f" (of which collector.total_frames fills {stored})"
    what += f" x {per_transition} bytes needs {format_bytes(needed)}"
    if storage == "memmap":
        where = rb_cfg.get("scratch_dir") or tempfile.gettempdir()
        free = free_bytes(where) if disk_free is None else disk_free
        if needed > free:
            raise ResourceError(
                f"{what} on the disk of replay_buffer.scratch_dir ({where}), which has {format_bytes(free)} free. "
                f"Lower replay_buffer.size (at most {free // per_transition} fit), or set replay_buffer.scratch_dir "
                "to a disk with room. Nothing was written."
            )
        return needed
    if device.type == "cuda" and memory is None:
        free, source = torch.cuda.mem_get_info(device)[0], f"free memory of {device}"
    else:
        free, source = memory if memory is not None else available_memory()
    if free is not None and needed > free:
        setting = "replay_buffer.storage=memmap (on disk, under replay_buffer.scratch_dir)"
        if device.type == "cuda":
            setting += " or device=cpu"
        raise ResourceError(
            f"{what}, more than the {format_bytes(free)} this run may use ({source}). Lower replay_buffer.size "
            f"(at most {math.floor(free / per_transition)} fit), or use {setting}. Nothing was written."
        )
    return needed
