"""Pieces of the offline recipe (``sota_scripts/atq_sac_offline.py``) that are not training code:
config validation, the dataset from a config, and the base-level feed.

Examples:
    >>> from omegaconf import OmegaConf
    >>> cfg = OmegaConf.create({"dataset": {"source": "hdf5", "path": None, "fraction": 1.5}})
    >>> c = Checker()
    >>> check_dataset_config(cfg.dataset, c)
    >>> print("\\n".join(c.errors))
    dataset.path must name a D4RL-format .hdf5 file when dataset.source='hdf5', got None.
    dataset.fraction must be a finite number > 0 and <= 1, got 1.5.
"""

from __future__ import annotations

import hashlib

from torchrl_atq.recipes.algorithms import OFFLINE_ALGOS, get_algorithm
from torchrl_atq.recipes.config import (
    ADAPTIVE,
    Checker,
    ConfigError,
    check_compile_config,
    check_estimator_config,
    check_network_config,
    check_optim_config,
    check_run_config,
    check_schedule_config,
    resolve_device,
    resume_metadata,
)
from torchrl_atq.recipes.data.readers import SOURCES, load_dataset
from torchrl_atq.recipes.data.replay import select_fraction
from torchrl_atq.recipes.data.scores import reference_scores
from torchrl_atq.recipes.data.transitions import OfflineDataset

__all__ = [
    "SOURCES",
    "FEEDS",
    "ConfigError",
    "check_algo_config",
    "check_dataset_config",
    "check_offline_config",
    "dataset_fingerprint",
    "dataset_from_config",
    "offline_resume_metadata",
    "reference_scores_from_config",
]

#: what the adaptive base level (eq. 11) is fed offline: the latest evaluation return, or the mean
#: episode return of the dataset (a fixed b for the whole run)
FEEDS = ("eval", "dataset")


def check_dataset_config(ds, c: Checker) -> None:
    """Check a ``dataset`` node (see ``conf/offline/dataset/*.yaml``)."""
    if not c.choice("dataset.source", ds.get("source"), SOURCES):
        return
    source = ds.get("source")
    if source == "hdf5":
        path = ds.get("path")
        if not isinstance(path, str) or not path:
            c.fail(f"dataset.path must name a D4RL-format .hdf5 file when dataset.source='hdf5', got {path!r}.")
    else:
        dsid = ds.get("dataset_id")
        if not isinstance(dsid, str) or not dsid:
            c.fail(f"dataset.dataset_id must be a {source} dataset id when dataset.source={source!r}, got {dsid!r}.")
    c.number("dataset.fraction", ds.get("fraction"), low=0.0, high=1.0, low_open=True)
    if ds.get("fraction_seed") is not None:
        c.integer("dataset.fraction_seed", ds.get("fraction_seed"), 0)
    lo, hi = ds.get("ref_min_score"), ds.get("ref_max_score")
    if (lo is None) != (hi is None):
        c.fail("dataset.ref_min_score and dataset.ref_max_score must be set together (or both null).")
    elif lo is not None and c.number("dataset.ref_min_score", lo) and c.number("dataset.ref_max_score", hi):
        if hi <= lo:
            c.fail(f"dataset.ref_max_score ({hi}) must be larger than dataset.ref_min_score ({lo}).")


def check_algo_config(cfg, c: Checker) -> None:
    """``algo`` (``conf/offline/algo/*.yaml``): a registered algorithm (:mod:`torchrl_atq.recipes.algorithms`)
    with valid settings. One whose actor term is not SAC's reparameterized one refuses any estimator
    but ``sac``; the SAC-N backbone, CQL and EDAC take any (``estimator=atq``: the ATQ actor term)."""
    algo = cfg.get("algo")
    if algo is None:
        c.fail(f"algo is missing: choose one of {', '.join(OFFLINE_ALGOS)} (algo=<name>, conf/offline/algo/).")
        return
    if not c.choice("algo.name", algo.get("name"), OFFLINE_ALGOS):
        from torchrl_atq.recipes.algorithms import ONLINE_ALGORITHMS

        if algo.get("name") in ONLINE_ALGORITHMS:
            c.fail(
                f"algo={algo.name} is an algorithm of the online recipe (sota_scripts/atq_sac_online.py "
                f"algo={algo.name}); its offline relatives here: td3_bc (TD3), sac_n (SAC)."
            )
        return
    algorithm = get_algorithm(algo.name)
    if cfg.estimator.kind != "sac" and not algorithm.accepts_estimator:
        accepting = [name for name in OFFLINE_ALGOS if get_algorithm(name).accepts_estimator]
        c.fail(
            f"algo={algo.name} trains its own actor term ({algorithm.summary}), not SAC's reparameterized "
            f"one; estimator.kind must be 'sac' (the algo's default), got {cfg.estimator.kind!r}. The ATQ "
            f"actor term is offered for {', '.join(accepting)} (e.g. algo=cql estimator=atq)."
        )
    if algorithm.check is not None:
        algorithm.check(algo, c)


def check_offline_config(cfg) -> None:
    """Check every value of ``conf/offline/offline.yaml``; raise one :class:`ConfigError` listing all problems."""
    c = Checker()
    check_run_config(cfg, c)
    check_dataset_config(cfg.dataset, c)
    check_estimator_config(cfg.estimator, c)
    check_algo_config(cfg, c)
    c.choice("scheduler.feed", cfg.scheduler.feed, FEEDS)

    opt = cfg.optim
    c.integer("optim.num_updates", opt.num_updates, 1)
    check_optim_config(opt, c, required=("actor_lr", "critic_lr", "alpha_lr"))  # no shared lr offline
    check_network_config(cfg.network, c)
    check_schedule_config(cfg, c, unit="updates")
    check_compile_config(cfg.compile, c)
    c.integer("eval.final_episodes", cfg.eval.final_episodes, 1)
    c.integer("eval.max_steps", cfg.eval.max_steps, 1)
    if cfg.estimator.base_level == ADAPTIVE and cfg.scheduler.feed == "eval" and cfg.eval.interval_updates == 0:
        c.fail(
            "scheduler.feed='eval' needs evaluations during training: set eval.interval_updates > 0 "
            "(or scheduler.feed='dataset', or a fixed estimator.base_level)."
        )
    c.raise_if_any()
    resolve_device(cfg.device)


def dataset_from_config(
    ds, *, seed: int, obs_dim: int | None = None, action_dim: int | None = None, env_id: str | None = None
) -> OfflineDataset:
    """Load the config's dataset, checked against the env's sizes; ``fraction`` of its episodes
    chosen with ``dataset.fraction_seed`` (``seed`` when null)."""
    dataset = load_dataset(
        ds.source,
        path=ds.get("path"),
        dataset_id=ds.get("dataset_id"),
        root=ds.get("root"),
        download=bool(ds.get("download", False)),
        expected_obs_dim=obs_dim,
        expected_action_dim=action_dim,
        env_id=env_id,
        terminate_on_end=bool(ds.get("terminate_on_end", False)),
    )
    fraction_seed = ds.get("fraction_seed")
    return select_fraction(dataset, float(ds.fraction), int(seed if fraction_seed is None else fraction_seed))


def dataset_fingerprint(dataset: OfflineDataset) -> str:
    """A short hash of the transitions' rewards, done flags and episode ids (the resume check)."""
    h = hashlib.sha256()
    for key in (("next", "reward"), ("next", "terminated"), "episode"):
        h.update(dataset.data[key].contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def offline_resume_metadata(cfg, specs: dict, dataset: OfflineDataset) -> dict:
    """The settings an offline checkpoint records and a resume must share: every setting except
    those of ``RESUMABLE_CHANGES``, ``optim.num_updates`` (a run may be extended) and where the
    dataset lives; the data itself by its size and :func:`dataset_fingerprint`."""
    metadata = resume_metadata(cfg, specs, recipe="offline")
    for key in ("optim.num_updates", "dataset.path", "dataset.root", "dataset.download"):
        metadata.pop(key, None)
    metadata.update({"dataset.transitions": len(dataset), "dataset.fingerprint": dataset_fingerprint(dataset)})
    return metadata


def reference_scores_from_config(ds, dataset: OfflineDataset) -> tuple[float, float, str]:
    """``(ref_min, ref_max, origin)`` normalizing the scores of the config's dataset: the config's
    overrides, else the file's metadata, else D4RL's table for the env family its names give
    (:func:`~torchrl_atq.recipes.data.scores.reference_scores`)."""
    return reference_scores(
        *(ds.get(k) for k in ("name", "dataset_id", "path")),
        dataset.name,
        metadata=dataset.metadata,
        ref_min_score=ds.get("ref_min_score"),
        ref_max_score=ds.get("ref_max_score"),
    )
