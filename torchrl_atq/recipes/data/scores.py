"""D4RL-normalized scores: the reference returns, the env families they belong to, the normalisation.

:func:`reference_scores` is the one place where the recipes and ``sota_scripts/make_dataset.py``
decide which (min, max) returns normalize a score: explicit values, else the dataset's metadata,
else D4RL's table for the env family a name mentions.

Examples:
    >>> lo, hi, origin = reference_scores("halfcheetah-medium-v2")
    >>> origin, round(normalized_score(5000.0, lo, hi), 2)
    ('d4rl:halfcheetah', 42.53)
"""

from __future__ import annotations

import math
import re
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

__all__ = [
    "D4RL_ENV_IDS",
    "D4RL_REF_SCORES",
    "NoReferenceScores",
    "env_family",
    "normalized_score",
    "reference_scores",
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

_FAMILY_ALIASES = {
    "halfcheetah": "halfcheetah",
    "cheetah": "halfcheetah",
    "hopper": "hopper",
    "walker2d": "walker2d",
    "walker": "walker2d",
    "ant": "ant",
}


class NoReferenceScores(ValueError):
    """No reference returns were given, the metadata has none and no name names a D4RL family."""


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
    *names: str | None,
    metadata: Mapping[str, Any] | None = None,
    ref_min_score: float | None = None,
    ref_max_score: float | None = None,
) -> tuple[float, float, str]:
    """The (min, max) returns that normalize scores, and where they came from.

    Priority: explicit ``ref_min_score`` / ``ref_max_score`` (both, ``"override"``), then the
    dataset's ``metadata`` (Minari's ``ref_min_score`` / ``ref_max_score``, or those written by
    ``sota_scripts/make_dataset.py``; ``"metadata"``), then D4RL's table for the first env family
    named by ``names`` (``None`` entries are skipped) or by the metadata's ``env_id`` /
    ``dataset_id`` (``"d4rl:<family>"``).

    Raises:
        NoReferenceScores: none of the three sources gives references.
        ValueError: only one of the two overrides, or references that are not finite with max > min.

    Examples:
        >>> reference_scores("halfcheetah-medium-v2")
        (-280.178953, 12135.0, 'd4rl:halfcheetah')
        >>> reference_scores(None, "runs/x.hdf5", "hopper-medium-v2")
        (-20.272305, 3234.3, 'd4rl:hopper')
        >>> reference_scores("x", metadata={"ref_min_score": 0.0, "ref_max_score": 10.0})
        (0.0, 10.0, 'metadata')
        >>> reference_scores("hopper", ref_min_score=1, ref_max_score=2)
        (1.0, 2.0, 'override')
        >>> reference_scores("pen-human-v1")
        Traceback (most recent call last):
        ...
        torchrl_atq.recipes.data.scores.NoReferenceScores: No reference scores for 'pen-human-v1': ...
    """
    if (ref_min_score is None) != (ref_max_score is None):
        raise ValueError("Give both ref_min_score and ref_max_score, or neither.")
    metadata = metadata or {}
    if ref_min_score is not None:
        lo, hi, origin = float(ref_min_score), float(ref_max_score), "override"
    elif metadata.get("ref_min_score") is not None and metadata.get("ref_max_score") is not None:
        lo, hi, origin = float(metadata["ref_min_score"]), float(metadata["ref_max_score"]), "metadata"
    else:
        candidates = [n for n in (*names, metadata.get("env_id"), metadata.get("dataset_id")) if n is not None]
        family = next((f for f in map(env_family, candidates) if f in D4RL_REF_SCORES), None)
        if family is None:
            shown = ", ".join(repr(str(n)) for n in candidates) or "no name"
            raise NoReferenceScores(
                f"No reference scores for {shown}: it names none of the D4RL env families "
                f"{sorted(D4RL_REF_SCORES)} and the dataset's metadata has no ref_min_score/ref_max_score. "
                "Give them (offline recipe: dataset.ref_min_score and dataset.ref_max_score; "
                "make_dataset.py: --ref-min-score and --ref-max-score)."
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
