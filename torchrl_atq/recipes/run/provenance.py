"""Which code produced a run: the git commit of the checkout the recipes were imported from.

A recipe run writes :func:`code_commit` into its ``summary.json`` (``code_commit``), so the study tools
can say which code made a record wherever its sweep dir lies (a scratch disk outside the repository
has no commit of its own).

Examples:
    >>> import tempfile
    >>> git_commit(tempfile.mkdtemp()) is None  # not inside a git checkout
    True
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

__all__ = ["code_commit", "git_commit"]


def git_commit(path: str | os.PathLike) -> str | None:
    """The commit checked out where ``path`` lies, with ``-dirty`` when tracked files differ from it;
    ``None`` outside a git checkout (or without git)."""
    try:
        head = subprocess.run(
            ["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(path), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return head + ("-dirty" if dirty else "")


def code_commit() -> str | None:
    """:func:`git_commit` of the checkout this package was imported from (``None`` for an installed,
    non-editable package)."""
    return git_commit(Path(__file__).resolve().parent)
