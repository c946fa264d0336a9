"""Validation of the recipes' Hydra configs: every mistake is reported before training starts.

Hydra already rejects unknown keys (the configs are in struct mode) and unknown group options
(``env=foo`` lists the available ones). This module checks the *values*: each problem becomes one
line of a :class:`ConfigError` that says which key is wrong, what it holds and what is accepted;
all problems are reported at once.

Examples:
    >>> from omegaconf import OmegaConf
    >>> cfg = OmegaConf.create({"estimator": {"kind": "atq", "max_level": 0, "beta": -1.0,
    ...                                       "base_level": "adaptive"}})
    >>> try:
    ...     check_estimator_config(cfg.estimator)
    ... except ConfigError as err:
    ...     print(err)
    Invalid configuration:
      - estimator.max_level must be an integer in [1, 30], got 0.
      - estimator.beta must be a finite number >= 0, got -1.0.
"""

from __future__ import annotations

import importlib.util
import math
from collections.abc import Iterable
from typing import Any

from torchrl_atq.estimators import ESTIMATORS, MAX_LEVEL_LIMIT, ONE_LEVEL_ESTIMATORS, TWO_LEVEL_ESTIMATORS
from torchrl_atq.loss import ACTOR_CRITIC_CALLS, ACTOR_CRITIC_DTYPES
from torchrl_atq.qmc import SCRAMBLES
from torchrl_atq.recipes.training.models import ACTIVATIONS

__all__ = [
    "ConfigError",
    "ONLINE_METADATA_DEFAULTS",
    "Checker",
    "MUJOCO_V5_ENVS",
    "ADAPTIVE",
    "check_estimator_config",
    "check_logger_backend",
    "check_online_config",
    "check_run_config",
    "flatten_config",
    "key_in",
    "resolve_device",
]

#: the Gymnasium MuJoCo -v5 ids the env group covers (any registered Gymnasium id is accepted)
MUJOCO_V5_ENVS = (
    "Ant-v5",
    "HalfCheetah-v5",
    "Hopper-v5",
    "Humanoid-v5",
    "HumanoidStandup-v5",
    "InvertedDoublePendulum-v5",
    "InvertedPendulum-v5",
    "Pusher-v5",
    "Reacher-v5",
    "Swimmer-v5",
    "Walker2d-v5",
)
#: ``estimator.base_level`` value that turns on the reward-driven base level (eq. 11)
ADAPTIVE = "adaptive"
LOGGER_BACKENDS = ("csv", "tensorboard", "wandb", "none")
STORAGES = ("tensor", "memmap")


# Why not Hydra structured configs (dataclasses in the ConfigStore, checked in __post_init__)?
# Tried with hydra 1.3.8 / omegaconf 2.3.1: (1) __post_init__ does not run when Hydra composes the
# config, only on OmegaConf.to_object(cfg), and there the first failing dataclass raises, so the
# "every problem at once" report is lost; (2) a wrong type (optim.lr=abc) fails inside Hydra as
# "Error merging override optim.lr=abc", before the recipe's checks and without the accepted range;
# (3) omegaconf 2.3 has no Union, so estimator.base_level ('adaptive' or an int) must be Any and
# checked here anyway; (4) the group options (env/, estimator/, dataset/, experiment/) stay YAML,
# so each key would still be written in the YAML, in the dataclass and where it is read. The key
# strings below are the price of messages that name the key, the value and what is accepted.
class ConfigError(ValueError):
    """A configuration value is wrong; the message lists every problem found."""


class Checker:
    """Collects configuration problems and raises them together.

    Examples:
        >>> c = Checker()
        >>> c.integer("optim.batch_size", 0, low=1)
        False
        >>> c.choice("logger.backend", "csvv", ("csv", "wandb"))
        False
        >>> c.raise_if_any()
        Traceback (most recent call last):
        ...
        torchrl_atq.recipes.config.ConfigError: Invalid configuration:
          - optim.batch_size must be an integer >= 1, got 0.
          - logger.backend must be one of 'csv', 'wandb', got 'csvv'.
    """

    def __init__(self) -> None:
        self.errors: list[str] = []

    def fail(self, message: str) -> None:
        self.errors.append(message)

    def integer(self, key: str, value: Any, low: int | None = None, high: int | None = None) -> bool:
        ok = isinstance(value, int) and not isinstance(value, bool)
        ok = ok and (low is None or value >= low) and (high is None or value <= high)
        if not ok:
            if low is not None and high is not None:
                rng = f"an integer in [{low}, {high}]"
            elif low is not None:
                rng = f"an integer >= {low}"
            else:
                rng = "an integer"
            self.fail(f"{key} must be {rng}, got {value!r}.")
        return ok

    def number(
        self,
        key: str,
        value: Any,
        low: float | None = None,
        high: float | None = None,
        low_open: bool = False,
        high_open: bool = False,
    ) -> bool:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        if ok and low is not None:
            ok = value > low if low_open else value >= low
        if ok and high is not None:
            ok = value < high if high_open else value <= high
        if not ok:
            parts = []
            if low is not None:
                parts.append(f"{'>' if low_open else '>='} {low:g}")
            if high is not None:
                parts.append(f"{'<' if high_open else '<='} {high:g}")
            rng = " and ".join(parts)
            self.fail(f"{key} must be a finite number{' ' + rng if rng else ''}, got {value!r}.")
        return ok

    def choice(self, key: str, value: Any, accepted: Iterable[Any]) -> bool:
        accepted = tuple(accepted)
        if value not in accepted:
            self.fail(f"{key} must be one of {', '.join(map(repr, accepted))}, got {value!r}.")
            return False
        return True

    def raise_if_any(self) -> None:
        if self.errors:
            raise ConfigError("Invalid configuration:\n" + "\n".join(f"  - {e}" for e in self.errors))


def check_estimator_config(est, checker: Checker | None = None, prefix: str = "estimator") -> None:
    """Check an ``estimator`` node: ``kind``, ``max_level`` (M), ``beta``, ``base_level`` and,
    if present, ``scramble`` and ``level_decay``.

    ``base_level`` is ``"adaptive"`` (eq. 11 from the latest return; needs a base level to adapt,
    so not for ``stochastic_qmc`` or ``sac``) or a fixed integer ``0 <= b < M`` (``0 <= b <= M``
    for the one-level kinds ``qmc``, ``mc`` and ``sac``).
    """
    own = checker is None
    c = checker or Checker()
    kind = est.get("kind")
    kind_ok = c.choice(f"{prefix}.kind", kind, ESTIMATORS)
    m = est.get("max_level")
    m_ok = c.integer(f"{prefix}.max_level", m, 1, MAX_LEVEL_LIMIT)
    c.number(f"{prefix}.beta", est.get("beta"), low=0.0)
    if "return_reference" in est:  # R_ref of eq. 11 (BaseLevelScheduler), any finite return
        c.number(f"{prefix}.return_reference", est.get("return_reference"))
    b = est.get("base_level")
    if b == ADAPTIVE:
        if kind_ok and kind in ("stochastic_qmc", "sac"):
            c.fail(
                f"{prefix}.base_level={ADAPTIVE!r} is meaningless for {prefix}.kind={kind!r} "
                f"(it has no base level); use a fixed integer such as 0. Adaptive base levels "
                f"work with: {', '.join(repr(k) for k in ESTIMATORS if k not in ('stochastic_qmc', 'sac'))}."
            )
    elif not (isinstance(b, int) and not isinstance(b, bool)):
        c.fail(f"{prefix}.base_level must be {ADAPTIVE!r} or an integer 0 <= b < max_level, got {b!r}.")
    elif m_ok:
        one_level = kind_ok and kind in ONE_LEVEL_ESTIMATORS  # plain 2^b points: b = M allowed
        if one_level and not 0 <= b <= m:
            c.fail(
                f"{prefix}.base_level must satisfy 0 <= b <= max_level={m} for {prefix}.kind={kind!r} "
                f"(2^base_level points), got {b}."
            )
        elif not one_level and not 0 <= b < m:
            c.fail(
                f"{prefix}.base_level must satisfy 0 <= b < max_level={m}, got {b} (b = max_level is "
                f"accepted only by the one-level kinds {sorted(ONE_LEVEL_ESTIMATORS)})."
            )
    if "scramble" in est:
        c.choice(f"{prefix}.scramble", est.get("scramble"), SCRAMBLES)
    if "level_decay" in est:
        c.number(f"{prefix}.level_decay", est.get("level_decay"), low=0.0, low_open=True)
    if own:
        c.raise_if_any()


def check_env_name(c: Checker, key: str, name: Any) -> None:
    if not isinstance(name, str):
        c.fail(f"{key} must be a Gymnasium environment id (a string), got {name!r}.")
        return
    try:
        import gymnasium as gym

        gym.spec(name)
    except Exception as err:  # gymnasium raises several error types for unknown / unloadable ids
        c.fail(
            f"{key}={name!r} is not a registered Gymnasium environment ({type(err).__name__}: "
            f"{str(err).splitlines()[0] if str(err) else ''}). The env config group covers: "
            f"{', '.join(MUJOCO_V5_ENVS)}; any registered Gymnasium id is accepted."
        )


def check_run_config(cfg, c: Checker) -> None:
    """The keys the online and offline recipes share: ``seed``, ``num_threads``, the ``env`` group,
    ``loss.*`` and ``logger.backend`` (whose package must be installed)."""
    c.integer("seed", cfg.seed, 0)
    restart = cfg.get("restart", False)
    if c.choice("restart", restart, (True, False)) and restart and cfg.resume:
        c.fail(f"restart=true starts a run over; it cannot be combined with resume={cfg.resume!r} (choose one).")
    if cfg.num_threads is not None:
        c.integer("num_threads", cfg.num_threads, 1)
    c.choice("progress_bar", cfg.get("progress_bar", True), (True, False))
    check_env_name(c, "env.name", cfg.env.name)
    c.number("env.beta", cfg.env.beta, low=0.0)
    c.integer("env.max_level", cfg.env.max_level, 1, MAX_LEVEL_LIMIT)
    c.choice("loss.actor_critic_call", cfg.loss.actor_critic_call, ACTOR_CRITIC_CALLS)
    c.choice("loss.deactivate_vmap", cfg.loss.deactivate_vmap, (True, False))
    c.choice("loss.actor_critic_dtype", cfg.loss.actor_critic_dtype, ("auto", None, *ACTOR_CRITIC_DTYPES))
    if cfg.loss.actor_chunk_rows not in ("auto", None):
        c.integer("loss.actor_chunk_rows", cfg.loss.actor_chunk_rows, 1)
    check_logger_backend(c, cfg.logger.backend)


#: the online recipe's ``loss=`` choices (conf/online/loss/*.yaml)
FAMILY_LOSSES = ("sac", "crossq", "tqc")


def check_family_loss_config(cfg, c: Checker) -> None:
    """The online recipe's ``loss`` group (``loss.name``: sac, crossq, tqc) and its settings: CrossQ's
    BatchRenorm momentum and policy delay, TQC's quantiles; ``optim.adam_betas``.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> c = Checker()
        >>> check_family_loss_config(OmegaConf.create({"loss": {"name": "tqc", "num_quantiles": 3,
        ...     "top_quantiles_to_drop_per_net": 3, "policy_delay": 1, "critic_num_cells": None},
        ...     "network": {"num_qvalue_nets": 2}, "optim": {"adam_betas": [0.9, 0.999]}}), c)
        >>> print(c.errors[0])
        loss.top_quantiles_to_drop_per_net=3 drops every quantile of a critic: it must be below loss.num_quantiles=3.
    """
    loss = cfg.loss
    if not c.choice("loss.name", loss.get("name"), FAMILY_LOSSES):
        return
    if loss.get("critic_num_cells") is not None:
        c.integer("loss.critic_num_cells", loss.critic_num_cells, 1)
    delay_ok = c.integer("loss.policy_delay", loss.get("policy_delay", 1), 1)
    if delay_ok and loss.get("policy_delay", 1) > 1 and loss.name != "crossq":
        c.fail(
            f"loss.policy_delay={loss.policy_delay} is CrossQ's setting (critic-only updates through its "
            f"qvalue_loss); loss={loss.name} updates the actor every time: use loss.policy_delay=1."
        )
    if loss.name == "crossq":
        c.number("loss.batch_renorm_momentum", loss.batch_renorm_momentum, low=0.0, high=1.0, low_open=True)
    if loss.name == "tqc":
        ok = c.integer("loss.num_quantiles", loss.num_quantiles, 1)
        ok = c.integer("loss.top_quantiles_to_drop_per_net", loss.top_quantiles_to_drop_per_net, 0) and ok
        if ok and loss.top_quantiles_to_drop_per_net >= loss.num_quantiles:
            c.fail(
                f"loss.top_quantiles_to_drop_per_net={loss.top_quantiles_to_drop_per_net} drops every quantile "
                f"of a critic: it must be below loss.num_quantiles={loss.num_quantiles}."
            )
    betas = cfg.optim.get("adam_betas", [0.9, 0.999])
    if not (len(betas) == 2 and all(isinstance(b, (int, float)) and 0 <= b < 1 for b in betas)):
        c.fail(f"optim.adam_betas must be two numbers in [0, 1), got {list(betas)!r}.")


def check_online_algo_config(cfg, c: Checker):
    """The online ``algo`` group: a registered online algorithm (``conf/online/algo/<name>.yaml``), the
    estimator only where its actor term is SAC's, the ``loss`` group's CrossQ / TQC only with
    ``algo=sac``, no setting of another algorithm, and the algorithm's own checks. Returns the
    :class:`~torchrl_atq.recipes.algorithms.base.Algorithm` (``None`` when the name is not one)."""
    from torchrl_atq.recipes.algorithms import ALGORITHMS, ONLINE_ALGORITHMS

    algo = cfg.get("algo") or {"name": "sac"}
    name = algo.get("name")
    if name in ALGORITHMS and name not in ONLINE_ALGORITHMS:
        c.fail(
            f"algo={name} is an algorithm of the offline recipe (sota_scripts/atq_sac_offline.py); the online "
            f"recipe's are: {', '.join(ONLINE_ALGORITHMS)}."
        )
        return None
    if not c.choice("algo.name", name, ONLINE_ALGORITHMS):
        return None
    algorithm = ONLINE_ALGORITHMS[name]
    kind = cfg.estimator.get("kind")
    if kind != "sac" and not algorithm.accepts_estimator:
        accepting = [n for n, a in ONLINE_ALGORITHMS.items() if a.accepts_estimator]
        c.fail(
            f"algo={name} has no SAC-style reparameterized stochastic actor ({algorithm.summary}), so "
            f"estimator.kind={kind!r} cannot apply to it; use estimator=sac (the algorithm's default). The ATQ "
            f"actor term is offered for: {', '.join(accepting)} (e.g. algo=sac estimator=atq)."
        )
    family = (cfg.get("loss") or {}).get("name", "sac")
    if name != "sac" and family != "sac":
        c.fail(
            f"loss={family} is a SAC-family critic loss (algo=sac's loss group); algo={name} has its own loss: "
            f"drop loss={family} (or use algo=sac loss={family})."
        )
    accepted = ("name", *algorithm.settings)
    for key in algo:
        if key in accepted:
            continue
        owners = [n for n, a in ONLINE_ALGORITHMS.items() if key in a.settings]
        whose = f"a setting of algo={'/'.join(owners)}" if owners else "not a setting of any online algorithm"
        c.fail(
            f"algo.{key} is {whose}, not of algo={name}; algo={name} accepts: "
            f"{', '.join('algo.' + k for k in accepted)}."
        )
    if algorithm.check is not None:
        algorithm.check(algo, c)
    return algorithm


#: the package each logger backend imports, and the extra that installs it
LOGGER_PACKAGES = {"tensorboard": "tensorboard", "wandb": "wandb"}


def check_logger_backend(c: Checker, backend: Any, key: str = "logger.backend") -> None:
    """``backend`` is one of :data:`LOGGER_BACKENDS` and its package is installed (TorchRL would
    only fail once the envs and models are built).

    Examples:
        >>> c = Checker()
        >>> check_logger_backend(c, "csv"); c.errors
        []
    """
    if not c.choice(key, backend, LOGGER_BACKENDS):
        return
    package = LOGGER_PACKAGES.get(backend)
    if package is not None and importlib.util.find_spec(package) is None:
        c.fail(
            f"{key}={backend!r} needs the {package!r} package, which is not installed: "
            f'pip install -e ".[{backend}]" (or pip install {package}); or use {key}=csv.'
        )


def check_network_config(net, c: Checker) -> None:
    """The ``network`` group shared by the online and offline recipes."""
    c.integer("network.num_cells", net.num_cells, 1)
    c.integer("network.depth", net.depth, 1)
    c.choice("network.activation", net.activation, ACTIVATIONS)
    c.integer("network.num_qvalue_nets", net.num_qvalue_nets, 1)
    c.number("network.scale_lb", net.get("scale_lb", 1e-4), low=0.0, low_open=True)  # the actor's smallest scale


def resolve_device(device: Any):
    """``None`` / ``"auto"`` -> CUDA when available, else CPU; otherwise the named device.

    Raises :class:`ConfigError` for an unknown device string or CUDA asked for without CUDA.

    Examples:
        >>> resolve_device("cpu")
        device(type='cpu')
    """
    import torch

    if device in (None, "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError) as err:
        raise ConfigError(
            f"Invalid configuration:\n  - device={device!r} is not a torch device ({err}); "
            "accepted: null/'auto', 'cpu', 'cuda', 'cuda:N', 'mps'."
        ) from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(
            f"Invalid configuration:\n  - device={device!r} but CUDA is not available on this "
            "machine; use device=cpu or device=auto."
        )
    return dev


def check_optim_config(opt, c: Checker, required: Iterable[str] = ()) -> None:
    """The ``optim`` keys both recipes share: batch size, gamma, Polyak, the initial alpha, and the
    per-group learning rates and gradient clipping where set (null: the shared ``lr`` / no clipping),
    or always for the keys in ``required``."""
    c.integer("optim.batch_size", opt.batch_size, 1)
    c.number("optim.gamma", opt.gamma, low=0.0, high=1.0, low_open=True)
    c.number("optim.target_update_polyak", opt.target_update_polyak, low=0.0, high=1.0, high_open=True)
    c.number("optim.alpha_init", opt.alpha_init, low=0.0, low_open=True)
    for key in ("actor_lr", "critic_lr", "alpha_lr", "max_grad_norm"):
        if opt.get(key) is not None or key in required:
            c.number(f"optim.{key}", opt.get(key), low=0.0, low_open=True)


def check_compile_config(comp, c: Checker) -> None:
    """``compile.compile`` (a bool), ``compile.scope`` (:data:`~torchrl_atq.recipes.training.update.COMPILE_SCOPES`)
    and ``compile.backend`` (a torch.compile backend name)."""
    from torch._dynamo import list_backends

    from torchrl_atq.recipes.training.update import COMPILE_SCOPES

    if not isinstance(comp.compile, bool):
        c.fail(f"compile.compile must be true or false, got {comp.compile!r}.")
    c.choice("compile.scope", comp.get("scope", "loss"), COMPILE_SCOPES)
    backend = comp.get("backend", "inductor")
    if backend not in list_backends(exclude_tags=()):
        c.fail(
            f"compile.backend must be a torch.compile backend ('inductor', 'aot_eager', 'eager' or another "
            f"name torch._dynamo.list_backends() gives), got {backend!r}."
        )


def check_schedule_config(cfg, c: Checker, unit: str) -> None:
    """The evaluation, checkpoint and log intervals (in the recipe's ``unit``: frames online, updates
    offline; 0 means never for evaluations and checkpoints), evaluation episodes, envs stepped side by
    side in an evaluation, its video (a bool; true needs the video extra) and checkpoints kept."""
    c.integer(f"eval.interval_{unit}", cfg.eval[f"interval_{unit}"], 0)
    c.integer("eval.episodes", cfg.eval.episodes, 1)
    c.integer("eval.num_envs", cfg.eval.get("num_envs", 1), 1)
    video = cfg.eval.get("video", False)
    if not isinstance(video, bool):
        c.fail(f"eval.video must be true or false, got {video!r}.")
    elif video and importlib.util.find_spec("imageio_ffmpeg") is None:
        c.fail(
            "eval.video=true writes mp4 files through imageio-ffmpeg, which is not installed: "
            'pip install -e ".[video]" (or set eval.video=false).'
        )
    c.integer(f"checkpoint.interval_{unit}", cfg.checkpoint[f"interval_{unit}"], 0)
    c.integer("checkpoint.keep", cfg.checkpoint.keep, 1)
    c.integer(f"logger.log_interval_{unit}", cfg.logger[f"log_interval_{unit}"], 1)


def check_online_config(cfg) -> None:
    """Check every value of the online recipe's config (``conf/online/online.yaml``); raise one
    :class:`ConfigError` listing all problems."""
    c = Checker()
    check_run_config(cfg, c)
    if cfg.env.solved_return is not None:
        c.number("env.solved_return", cfg.env.solved_return)
    check_estimator_config(cfg.estimator, c)
    algorithm = check_online_algo_config(cfg, c)
    check_family_loss_config(cfg, c)
    on_policy = algorithm is not None and algorithm.on_policy

    col = cfg.collector
    ok_total = c.integer("collector.total_frames", col.total_frames, 1)
    ok_fpb = c.integer("collector.frames_per_batch", col.frames_per_batch, 1)
    if ok_total and ok_fpb and not on_policy and col.total_frames % col.frames_per_batch:
        c.fail(
            f"collector.total_frames={col.total_frames} must be a multiple of "
            f"collector.frames_per_batch={col.frames_per_batch} (so that a run, resumed or not, "
            "ends at exactly total_frames)."
        )
    c.integer("collector.init_random_frames", col.init_random_frames, 0)
    num_envs = col.get("num_envs", 1)
    ok_workers = c.integer("collector.num_workers", col.num_workers, 1)
    ok_envs = c.integer("collector.num_envs", num_envs, 1)
    fpb_key, fpb = "collector.frames_per_batch", col.frames_per_batch
    if on_policy:  # the learner's batch (PPO: algo.frames_per_batch) is what the collector yields
        fpb_key, fpb = "algo.frames_per_batch", cfg.algo.get("frames_per_batch")
        ok_fpb = isinstance(fpb, int) and fpb >= 1
        if ok_fpb and ok_total and col.total_frames < fpb:
            c.fail(
                f"collector.total_frames={col.total_frames} is less than one batch of algo={cfg.algo.name} "
                f"(algo.frames_per_batch={fpb}): the run trains on whole batches; give at least {fpb} frames."
            )
    if ok_fpb and ok_workers and ok_envs and fpb % (col.num_workers * num_envs):
        c.fail(
            f"{fpb_key}={fpb} must be a multiple of collector.num_workers x "
            f"collector.num_envs = {col.num_workers * num_envs} (every env steps as often in a batch)."
        )
    c.integer("collector.max_episode_steps", col.max_episode_steps, 1)

    rb = cfg.replay_buffer
    c.integer("replay_buffer.size", rb.size, 1)
    c.choice("replay_buffer.storage", rb.storage, STORAGES)

    opt = cfg.optim
    c.number("optim.lr", opt.lr, low=0.0, low_open=True)
    c.number("optim.weight_decay", opt.weight_decay, low=0.0)
    c.number("optim.adam_eps", opt.adam_eps, low=0.0, low_open=True)
    c.number("optim.utd_ratio", opt.utd_ratio, low=0.0, low_open=True)
    check_optim_config(opt, c)
    check_network_config(cfg.network, c)
    check_schedule_config(cfg, c, unit="frames")

    comp = cfg.compile
    check_compile_config(comp, c)
    c.choice("compile.cudagraphs", comp.cudagraphs, (True, False))
    if comp.cudagraphs and cfg.estimator.kind in TWO_LEVEL_ESTIMATORS:
        c.fail(
            f"compile.cudagraphs=true needs fixed tensor shapes, but estimator.kind="
            f"{cfg.estimator.kind!r} draws a different number of points every update; use "
            "cudagraphs only with 'sac', 'qmc' or 'mc' with a fixed base_level."
        )
    if comp.cudagraphs and cfg.estimator.base_level == ADAPTIVE:
        c.fail("compile.cudagraphs=true needs a fixed estimator.base_level (adaptive b changes shapes).")
    delay = cfg.loss.get("policy_delay", 1)
    if comp.cudagraphs and isinstance(delay, int) and delay > 1:
        c.fail(
            f"compile.cudagraphs=true captures one update, but loss.policy_delay={delay} alternates "
            "critic-only and full updates; use loss.policy_delay=1 or compile.cudagraphs=false."
        )
    if algorithm is not None and algorithm.name != "sac":
        algo_delay = dict(algorithm.update_settings).get("policy_delay", 1)
        if comp.cudagraphs and (on_policy or algo_delay > 1):
            why = "trains in epochs of minibatches" if on_policy else "alternates critic-only and full updates"
            c.fail(
                f"compile.cudagraphs=true captures one update, but algo={algorithm.name} {why}; use "
                "compile.cudagraphs=false."
            )
        if comp.compile and on_policy:
            c.fail(
                f"compile.compile=true compiles the replay-buffer update step, which algo={algorithm.name} "
                "does not use (its learner trains on each batch eagerly); use compile.compile=false."
            )
    c.raise_if_any()
    dev = resolve_device(cfg.device)
    if comp.cudagraphs and dev.type != "cuda":
        raise ConfigError("Invalid configuration:\n  - compile.cudagraphs=true needs a CUDA device.")


#: the online settings that checkpoints written before they existed do not record, with the value
#: those runs had: the online recipe trained the SAC family only (CHANGELOG 0.2.0, "algo= online"); PPO
#: and RPO had a TanhNormal actor before ``algo.distribution``. Study records have their own table,
#: ``torchrl_atq.analysis.study.RECORD_DEFAULTS`` (settings outside the arm's ``algo.*`` keys)
ONLINE_METADATA_DEFAULTS = {"algo.name": "sac", "algo.distribution": "tanh_normal"}

#: config keys a resumed run may change (everything else must match the checkpoint)
RESUMABLE_CHANGES = (
    "resume",
    "restart",
    "run_label",  # the online run's name in its run dir (naming only)
    "device",
    "num_threads",
    "progress_bar",
    "collector.total_frames",
    "collector.num_workers",
    "collector.num_envs",
    "eval",
    "checkpoint",
    "logger",
    "compile",
    # how the critics are called and in what chunks: the same values (loss.actor_critic_dtype is
    # not here: a resume in another precision would change what is trained)
    "loss.actor_critic_call",
    "loss.deactivate_vmap",
    "loss.actor_chunk_rows",
    "replay_buffer.scratch_dir",
)


def key_in(key: str, prefixes) -> bool:
    """Whether the flat config ``key`` is one of ``prefixes`` or lies under one of them.

    Examples:
        >>> key_in("eval.episodes", ("eval", "seed")), key_in("evaluation", ("eval",))
        (True, False)
    """
    return any(key == k or key.startswith(k + ".") for k in prefixes)


def flatten_config(node: dict, prefix: str = "") -> dict:
    """``{"a.b.c": value}`` for every leaf of a nested dict (a config container).

    Examples:
        >>> flatten_config({"seed": 0, "optim": {"lr": 3e-4, "adam": {"eps": 1e-8}}})
        {'seed': 0, 'optim.lr': 0.0003, 'optim.adam.eps': 1e-08}
    """
    out = {}
    for key, value in node.items():
        if isinstance(value, dict):
            out.update(flatten_config(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def resume_metadata(cfg, specs: dict | None = None, recipe: str = "online") -> dict:
    """The facts a resumed run must share with its checkpoint: every resolved config value except
    :data:`RESUMABLE_CHANGES`, plus the env's observation / action sizes.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.create({"seed": 0, "resume": None, "optim": {"lr": 3e-4},
        ...                         "eval": {"episodes": 5}})
        >>> resume_metadata(cfg, {"obs_dim": 4, "action_dim": 1})
        {'action_dim': 1, 'obs_dim': 4, 'recipe': 'online', 'optim.lr': 0.0003, 'seed': 0}
    """
    from omegaconf import OmegaConf

    flat: dict = {"recipe": recipe}
    if specs is not None:
        flat["obs_dim"] = int(specs["obs_dim"])
        flat["action_dim"] = int(specs["action_dim"])

    container = OmegaConf.to_container(cfg, resolve=True)
    container.pop("hydra", None)
    for name, value in flatten_config(container).items():
        if not key_in(name, RESUMABLE_CHANGES):
            flat[name] = value
    return dict(sorted(flat.items(), key=lambda kv: (kv[0] not in ("recipe", "obs_dim", "action_dim"), kv[0])))
