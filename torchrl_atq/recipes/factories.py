"""Factories that build one piece of a training run each from the recipe's Hydra config.

They play the part of ``utils.py`` in TorchRL's sota-implementations (``make_environment``,
``make_collector``, ``make_loss_module`` ...): the online and the offline script build their
models, loss, scheduler, update step and logger through the same functions, so the same config
key means the same thing in both and a change is made once.

Examples:
    >>> from omegaconf import OmegaConf
    >>> cfg = OmegaConf.create({
    ...     "seed": 0,
    ...     "estimator": {"kind": "atq", "max_level": 3, "base_level": "adaptive", "scramble": "owen",
    ...                   "level_decay": 1.0, "beta": 1e-3, "return_reference": 0.0},
    ...     "network": {"num_cells": 16, "depth": 2, "activation": "relu", "scale_lb": 1e-4,
    ...                 "num_qvalue_nets": 2},
    ...     "optim": {"lr": 1e-3, "alpha_init": 1.0, "gamma": 0.99, "target_update_polyak": 0.995},
    ...     "loss": {"deactivate_vmap": False, "actor_critic_call": "auto", "actor_critic_dtype": None,
    ...              "actor_chunk_rows": "auto"}})
    >>> import torch
    >>> from torchrl.data import Bounded
    >>> specs = {"obs_dim": 3, "action_spec": Bounded(-torch.ones(2), torch.ones(2), (2,))}
    >>> actor, qvalue = make_models(cfg, specs)
    >>> loss = make_loss_module(cfg, actor, qvalue)
    >>> scheduler = make_scheduler(cfg, loss)
    >>> update = make_update(cfg, loss)
    >>> loss.sampler.base_level, scheduler.beta, update.optimizer.param_groups[0]["lr"]
    (2, 0.001, 0.001)
"""

from __future__ import annotations

import atexit
import fcntl
import os
import shutil
import tempfile
import warnings
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import LazyMemmapStorage, LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvCreator

from ..actor_term import SharedPointActorTerm
from ..scheduler import BaseLevelScheduler
from .algorithms import SAC_N_ALGOS, get_algorithm
from .config import ADAPTIVE
from .run.logging import make_run_logger  # re-exported: a run's logger from its config
from .training.envs import make_env
from .training.evaluation import GymnasiumEvalEnv, video_path
from .training.models import make_atq_loss, make_sac_models
from .training.update import CudaGraphUpdate, SACUpdate

__all__ = [
    "algo_common",
    "algo_label",
    "algo_settings",
    "collector_devices",
    "eval_video_path",
    "make_baseline_loss",
    "recipe_common",
    "shared_point_settings",
    "make_exploration_policy",
    "make_learner",
    "online_algorithm",
    "online_common",
    "recipe_of",
    "make_collector",
    "make_eval_env",
    "make_loss_module",
    "make_models",
    "make_online_replay_buffer",
    "make_run_logger",
    "make_scheduler",
    "make_update",
    "make_update_step",
    "replay_keys",
]


def recipe_of(cfg) -> str:
    """``"offline"`` or ``"online"``: the recipe a config belongs to (its ``recipe`` key where it has one,
    as a checkpoint's settings do; else offline where it names a dataset)."""
    recipe = cfg.get("recipe")
    if recipe is not None:
        return str(recipe)
    return "offline" if cfg.get("dataset") is not None else "online"


def algo_settings(cfg) -> dict:
    """The ``algo`` node as a plain dict (its ``name`` included): the settings an algorithm module's
    factories take."""
    return OmegaConf.to_container(cfg.algo, resolve=True)


def algo_label(cfg) -> str:
    """The algorithm an offline run trains, as the study tables name it: ``cql``, ``iql``, ``bc``, ``edac``,
    ``awac`` (``cql-atq``, ``edac-atq``: with the ATQ actor term); in the SAC-N family ``sac_n`` for
    SAC's one-sample actor term, else the estimator kind (``atq``, ``qmc``, ...)."""
    return get_algorithm(str(cfg.algo.name)).label(str(cfg.estimator.kind))


def shared_point_settings(cfg) -> dict:
    """The :func:`~torchrl_atq.recipes.training.models.actor_term_kwargs` of a recipe config:
    ``cfg.estimator`` (an adaptive base level starts at ``M - 1``: ``base_level=None``), ``cfg.loss``'s
    critic-call settings and ``cfg.seed``.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.create({"seed": 3, "estimator": {"kind": "atq", "max_level": 4,
        ...     "base_level": "adaptive", "scramble": "owen", "level_decay": 1.0},
        ...     "loss": {"actor_critic_call": "auto", "actor_critic_dtype": None, "actor_chunk_rows": "auto"}})
        >>> shared_point_settings(cfg)["base_level"], shared_point_settings(cfg)["seed"]
        (None, 3)
    """
    est, loss = cfg.estimator, cfg.loss
    return {
        "estimator": est.kind,
        "max_level": int(est.max_level),
        "base_level": None if est.base_level == ADAPTIVE else int(est.base_level),
        "scramble": est.scramble,
        "level_decay": est.level_decay,
        "seed": cfg.seed,
        "actor_critic_call": loss.actor_critic_call,
        "actor_critic_dtype": loss.actor_critic_dtype,
        "actor_chunk_rows": loss.actor_chunk_rows,
    }


def recipe_common(cfg, *, obs_dim: int | None, device: torch.device | str = "cpu") -> dict:
    """The plain values both recipes' algorithm factories take, read from the config once: ``gamma``,
    ``num_qvalue_nets``, ``deactivate_vmap``, ``obs_dim``, ``network`` (a dict) and ``device``."""
    network = OmegaConf.to_container(cfg.network, resolve=True) if cfg.get("network") is not None else {}
    return {
        "gamma": float(cfg.optim.gamma),
        "num_qvalue_nets": int(network.get("num_qvalue_nets", 2)),
        "deactivate_vmap": bool((cfg.get("loss") or {}).get("deactivate_vmap", False)),
        "obs_dim": obs_dim,
        "network": network,
        "device": device,
    }


def algo_common(cfg, *, obs_dim: int | None, device: torch.device | str = "cpu") -> dict:
    """The offline algorithms' :func:`recipe_common` plus ``alpha_init`` and ``shared_point`` (the
    actor-term settings: :func:`shared_point_settings`) where the algorithm accepts an estimator, else ``None``."""
    algorithm = get_algorithm(str(cfg.algo.name))
    return {
        **recipe_common(cfg, obs_dim=obs_dim, device=device),
        "alpha_init": float(cfg.optim.get("alpha_init", 1.0)),
        "shared_point": shared_point_settings(cfg) if algorithm.accepts_estimator else None,
    }


def make_baseline_loss(cfg, actor, qvalue, *, obs_dim: int | None = None, device: torch.device | str = "cpu"):
    """The offline loss of ``cfg.algo.name``, from its module of :mod:`~torchrl_atq.recipes.algorithms`, with
    the settings of ``cfg.algo`` (``conf/offline/algo/<name>.yaml``: :func:`algo_settings`) and the recipe's
    shared values (:func:`algo_common`).

    Examples:
        >>> import torch
        >>> from omegaconf import OmegaConf
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
        >>> actor, qvalue = make_sac_models(3, spec, num_cells=16)
        >>> cfg = OmegaConf.create({"algo": {"name": "iql", "temperature": 3.0, "expectile": 0.7,
        ...     "num_qvalue_nets": 2}, "network": {"num_cells": 16, "depth": 2, "activation": "relu"},
        ...     "optim": {"gamma": 0.99}, "loss": {"deactivate_vmap": False}, "estimator": {"kind": "sac"}})
        >>> loss = make_baseline_loss(cfg, actor, qvalue, obs_dim=3)
        >>> type(loss).__name__, algo_label(cfg)
        ('IQLLoss', 'iql')
    """
    algorithm = get_algorithm(str(cfg.algo.name))
    return algorithm.make_loss(algo_settings(cfg), actor, qvalue, algo_common(cfg, obs_dim=obs_dim, device=device))


def eval_video_path(cfg, run_dir: str | os.PathLike, step: int) -> Path | None:
    """Where a recipe's evaluation at ``step`` (frames online, updates offline) writes its video
    (:func:`~torchrl_atq.recipes.training.evaluation.video_path`) with ``eval.video: true``; ``None`` without it.

    Examples:
        >>> eval_video_path(OmegaConf.create({"eval": {"video": True}}), "runs/a", 2000).as_posix()
        'runs/a/videos/eval_2000.mp4'
        >>> eval_video_path(OmegaConf.create({"eval": {"episodes": 5}}), "runs/a", 2000) is None
        True
    """
    if not bool((cfg.get("eval") or {}).get("video", False)):
        return None
    return video_path(run_dir, step)


def online_algorithm(cfg):
    """The online recipe's :class:`~torchrl_atq.recipes.algorithms.base.Algorithm` of ``cfg.algo.name``
    (``sac`` where the config has no ``algo``: the settings of a checkpoint written before the online
    recipe had algorithms)."""
    name = str((cfg.get("algo") or {}).get("name", "sac"))
    return get_algorithm(name, recipe="online")


def online_common(cfg, specs: dict | None = None, device: torch.device | str = "cpu") -> dict:
    """The plain values every online algorithm's factories may take, read from the config once:
    ``gamma``, ``num_qvalue_nets``, ``deactivate_vmap``, ``obs_dim``, ``action_spec``, ``network`` (a dict),
    ``device``, ``seed`` and ``total_frames`` (the run's ``collector.total_frames``; ``None`` where the
    settings do not hold it: those of a checkpoint, whose run may be extended)."""
    total_frames = (cfg.get("collector") or {}).get("total_frames")
    return {
        **recipe_common(cfg, obs_dim=None if specs is None else specs["obs_dim"], device=device),
        "action_spec": None if specs is None else specs["action_spec"],
        "seed": int(cfg.seed),
        # None in a checkpoint's settings (a resume may change it): a loaded policy does not train
        "total_frames": None if total_frames is None else int(total_frames),
    }


def _algorithm_of(cfg):
    """The run's algorithm in its recipe's registry (``None`` for an offline config without ``algo``)."""
    if recipe_of(cfg) == "offline":
        return None if cfg.get("algo") is None else get_algorithm(str(cfg.algo.name))
    return online_algorithm(cfg)


def make_models(cfg: DictConfig, specs: dict, device: torch.device | str = "cpu"):
    """``(actor, qvalue)`` for the env described by ``specs`` (:func:`~torchrl_atq.recipes.training.envs.env_specs`),
    sized by ``cfg.network`` (:func:`~torchrl_atq.recipes.training.models.make_sac_models`); ``loss=crossq``:
    BatchRenorm critics of ``loss.critic_num_cells`` units, ``loss=tqc``: ``loss.num_quantiles`` outputs.
    An algorithm with models of its own (TD3's deterministic actor, PPO's state-value critic, AWAC's
    Gaussian actor) builds them from its module of :mod:`~torchrl_atq.recipes.algorithms`."""
    net, loss = cfg.network, cfg.get("loss") or {}
    algorithm = _algorithm_of(cfg)
    if algorithm is not None and algorithm.make_models is not None:  # e.g. TD3's or AWAC's actor
        network = OmegaConf.to_container(net, resolve=True)
        return algorithm.make_models(algo_settings(cfg), specs["obs_dim"], specs["action_spec"], network, device)
    name = loss.get("name", "sac")
    return make_sac_models(
        specs["obs_dim"],
        specs["action_spec"],
        num_cells=net.num_cells,
        depth=net.depth,
        activation=net.activation,
        scale_lb=net.scale_lb,
        critic_num_cells=loss.get("critic_num_cells"),
        critic_outputs=int(loss.num_quantiles) if name == "tqc" else 1,
        critic_batch_renorm_momentum=loss.batch_renorm_momentum if name == "crossq" else None,
        device=device,
    )


def make_loss_module(cfg: DictConfig, actor, qvalue, device: torch.device | str = "cpu", *, specs: dict | None = None):
    """The loss of the run. The SAC family (the online ``algo=sac``, and the offline ``algo=atq|sac_n``): the
    :class:`~torchrl_atq.loss.ATQSACLoss` of ``cfg.estimator`` (``kind="sac"`` is TorchRL's SACLoss),
    with ``cfg.network.num_qvalue_nets`` critics, ``cfg.optim``'s alpha_init and gamma, ``cfg.loss``'s
    critic-call settings and a sampler stream seeded by ``cfg.seed``; an adaptive base level starts at
    ``M - 1`` (eq. 11 before any return is known). Another algorithm: its loss from its module of
    :mod:`~torchrl_atq.recipes.algorithms` (offline: :func:`make_baseline_loss`,
    IQL needing ``specs`` for its value network; online: the module's ``make_loss`` with
    :func:`online_common`)."""
    if recipe_of(cfg) == "offline" and cfg.get("algo") is not None:  # the algorithm's own factory
        obs_dim = None if specs is None else specs["obs_dim"]
        return make_baseline_loss(cfg, actor, qvalue, obs_dim=obs_dim, device=device)
    algorithm = online_algorithm(cfg) if recipe_of(cfg) == "online" else None
    if algorithm is not None and algorithm.make_loss is not None:  # TD3, DDPG, PPO, ...
        return algorithm.make_loss(algo_settings(cfg), actor, qvalue, online_common(cfg, specs, device))
    name = (cfg.get("loss") or {}).get("name", "sac")
    family = {}  # the online loss=crossq|tqc: ATQCrossQLoss / ATQTQCLoss with their own settings
    if name == "tqc":
        family = {"top_quantiles_to_drop_per_net": int(cfg.loss.top_quantiles_to_drop_per_net)}
    return make_atq_loss(
        actor,
        qvalue,
        loss_name=name,
        **family,
        **shared_point_settings(cfg),  # estimator, sampler seed, critic-call settings
        num_qvalue_nets=int(cfg.network.num_qvalue_nets),
        alpha_init=cfg.optim.alpha_init,
        gamma=cfg.optim.gamma,
        deactivate_vmap=cfg.loss.deactivate_vmap,
        device=device,
    )


def make_exploration_policy(cfg: DictConfig, actor, specs: dict, device: torch.device | str = "cpu"):
    """The online collector's policy: the actor with the algorithm's exploration (TD3's and DDPG's
    noise: its module's ``make_exploration``), or the actor itself (SAC's and PPO's stochastic actors)."""
    algorithm = online_algorithm(cfg)
    if algorithm.make_exploration is None:
        return actor
    return algorithm.make_exploration(algo_settings(cfg), actor, specs["action_spec"], device)


def make_learner(cfg: DictConfig, loss, specs: dict | None = None, device: torch.device | str = "cpu"):
    """An on-policy algorithm's learner (PPO's epochs of minibatches on each collected batch: its
    module's ``make_learner``), or ``None`` for an algorithm that learns from a replay buffer."""
    algorithm = online_algorithm(cfg)
    if not algorithm.on_policy:
        return None
    return algorithm.make_learner(algo_settings(cfg), loss, online_common(cfg, specs, device))


def make_scheduler(cfg: DictConfig, loss) -> BaseLevelScheduler | None:
    """eq. 11's :class:`~torchrl_atq.scheduler.BaseLevelScheduler` on ``loss`` when
    ``estimator.base_level`` is ``adaptive`` (with ``estimator.beta`` and ``return_reference``), else ``None``."""
    est = cfg.estimator
    if est.base_level != ADAPTIVE or not isinstance(loss, SharedPointActorTerm):
        return None
    return BaseLevelScheduler(loss, beta=est.beta, return_reference=est.return_reference)


def make_update(cfg: DictConfig, loss) -> SACUpdate:
    """The :class:`~torchrl_atq.recipes.training.update.SACUpdate` of ``cfg.optim`` (``lr``, or the offline
    recipe's ``actor_lr`` / ``critic_lr``; ``alpha_lr``, weight decay, Adam's eps, clipping, Polyak)
    and ``cfg.compile`` where the config has one; Adam's betas and CrossQ's ``loss.policy_delay``. Keys a
    recipe does not have take SACUpdate's defaults.
    The outputs summed are every ``loss_*`` but for the offline ``algo=cql`` (``update_loss_keys``)."""
    optim = cfg.optim
    algorithm = _algorithm_of(cfg)
    compile_cfg = cfg.get("compile") or OmegaConf.create({})
    kind = (cfg.get("estimator") or {}).get("kind", "sac")
    sac_family = algorithm is None or algorithm.name in (*SAC_N_ALGOS, "sac")
    if compile_cfg.get("compile", False) and kind != "sac" and sac_family:
        warnings.warn(
            f"compile.compile=true with estimator.kind={kind!r}: on the CPU the compiled ATQ / QMC update was "
            "never faster than the eager one (inductor's ReLU-mask kernels on the points x states rows; "
            "docs/performance.md has what compiling gained and lost per setting).",
            stacklevel=2,
        )
    # CrossQ's loss.policy_delay online; an offline algorithm's own (TD3+BC: 2, targets with the actor)
    delay = {"policy_delay": int((cfg.get("loss") or {}).get("policy_delay", 1))}
    if algorithm is not None:  # TD3: 2, with the targets and TD3Loss's value_loss
        delay.update(algorithm.update_settings)
    return SACUpdate(
        loss,
        lr=optim.get("lr", 3e-4),
        actor_lr=optim.get("actor_lr"),
        critic_lr=optim.get("critic_lr"),
        alpha_lr=optim.get("alpha_lr"),  # null: the actor's and critics' lr
        weight_decay=optim.get("weight_decay", 0.0),
        adam_eps=optim.get("adam_eps", 1e-8),
        max_grad_norm=optim.get("max_grad_norm"),
        target_update_polyak=optim.target_update_polyak,
        compile=bool(compile_cfg.get("compile", False)),
        compile_mode=compile_cfg.get("compile_mode"),
        compile_scope=compile_cfg.get("scope", "loss"),
        compile_backend=compile_cfg.get("backend", "inductor"),
        loss_keys=None if algorithm is None else algorithm.update_loss_keys,
        adam_betas=tuple(optim.get("adam_betas", (0.9, 0.999))),
        capturable=bool(compile_cfg.get("cudagraphs", False)),  # a graph capture of Adam's step needs it
        **delay,
    )


def make_update_step(cfg: DictConfig, update: SACUpdate):
    """What the online loop calls per update: ``update`` itself, or with ``compile.cudagraphs`` the
    update captured in a CUDA graph (:class:`~torchrl_atq.recipes.training.update.CudaGraphUpdate`; fixed
    shapes only, its counters and point sets kept right under replay)."""
    if not cfg.compile.cudagraphs:
        return update
    return CudaGraphUpdate(update, warmup=5)


def make_online_replay_buffer(cfg: DictConfig, device: torch.device | str = "cpu") -> TensorDictReplayBuffer:
    """An empty replay buffer of ``replay_buffer.size`` transitions in RAM (``storage: tensor``) or on
    disk under ``scratch_dir`` (``memmap``), sampling ``optim.batch_size``. The offline recipe's buffer
    holds a dataset instead: :func:`~torchrl_atq.recipes.data.replay.make_replay_buffer`."""
    rb = cfg.replay_buffer
    device = torch.device(device)
    if rb.storage == "memmap":
        # TorchRL's memmap storage lives on the CPU only: its batches are pinned for a CUDA run, and
        # the loop moves each to the device without blocking
        storage = LazyMemmapStorage(rb.size, scratch_dir=own_scratch_dir(rb.scratch_dir), device="cpu")
        pin = device.type == "cuda"
    else:
        storage, pin = LazyTensorStorage(rb.size, device=device), False
    return TensorDictReplayBuffer(storage=storage, batch_size=cfg.optim.batch_size, pin_memory=pin)


_SCRATCH_LOCKS: dict = {}  # this process's scratch dirs -> their open, locked files


def own_scratch_dir(scratch_dir: str | os.PathLike | None) -> str | None:
    """A directory of this process's own under ``scratch_dir`` for a memmap replay buffer
    (``None``: TorchRL's temporary files).

    TorchRL names the memmap files by the entries they hold, so a second buffer in the same
    ``scratch_dir`` (a relaunched run loading its checkpoint, a sweep's runs sharing the setting)
    would find the files of the first and refuse to start. Each process gets
    ``<scratch_dir>/replay-<random>/``, holding an ``flock`` on its ``.lock`` while it lives. The dirs
    of processes that died (their lock free) are removed here, with one printed line: their
    contents are working copies, as each checkpoint holds its own copy of the buffer. A process that
    ends normally removes its own.

    Examples:
        >>> import tempfile
        >>> root = tempfile.mkdtemp()
        >>> a, b = own_scratch_dir(root), own_scratch_dir(root)
        >>> a != b and Path(a).parent == Path(b).parent == Path(root)
        True
    """
    if scratch_dir is None:
        return None
    root = Path(scratch_dir).expanduser()
    root.mkdir(parents=True, exist_ok=True)
    for old in root.glob("replay-*"):
        if old.is_dir() and str(old) not in _SCRATCH_LOCKS and not _locked(old / ".lock"):
            size = sum(f.stat().st_size for f in old.rglob("*") if f.is_file())
            shutil.rmtree(old, ignore_errors=True)
            print(f"Removed {old}: the memmap replay buffer of a process that ended ({size / 2**20:.1f} MiB).")
    path = Path(tempfile.mkdtemp(prefix="replay-", dir=root))
    lock = open(path / ".lock", "w")  # noqa: SIM115 (held open, and locked, for the process's life)
    fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    _SCRATCH_LOCKS[str(path)] = lock
    if len(_SCRATCH_LOCKS) == 1:
        atexit.register(_remove_own_scratch_dirs)
    return str(path)


def _locked(lock_file: Path) -> bool:
    """Whether a live process holds ``lock_file``'s flock."""
    try:
        with open(lock_file) as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(f, fcntl.LOCK_UN)
            return False
    except FileNotFoundError:  # a dir being made (its lock file comes next): in use
        return True


def _remove_own_scratch_dirs() -> None:
    for path, lock in list(_SCRATCH_LOCKS.items()):
        shutil.rmtree(path, ignore_errors=True)
        lock.close()
        _SCRATCH_LOCKS.pop(path, None)


def collector_devices(device: torch.device | str, storage: str = "tensor") -> dict:
    """The collector's device arguments for a policy on ``device``: on the CPU everything there; on
    an accelerator the env on the CPU and the policy on the device (TorchRL's convention: one copy
    of the observation up and of the action down per step, not the env's tensors on the device),
    with the batches stored where the replay buffer keeps them (the CPU for ``memmap``).

    Examples:
        >>> collector_devices("cpu")
        {'device': device(type='cpu'), 'storing_device': device(type='cpu')}
        >>> collector_devices("cuda", "memmap")["env_device"], collector_devices("cuda", "memmap")["storing_device"]
        (device(type='cpu'), device(type='cpu'))
    """
    device = torch.device(device)
    cpu = torch.device("cpu")
    if device.type == "cpu":
        return {"device": device, "storing_device": device}
    return {"env_device": cpu, "policy_device": device, "storing_device": cpu if storage == "memmap" else device}


def replay_keys(loss) -> list:
    """The entries of a collected batch that the online replay buffer stores: what the loss reads
    (``loss.in_keys``: observation, action, next observation, reward, done, terminated) and
    ``("next", "truncated")`` (``make_dataset.py medium-replay`` reads the episode ends from it). The
    policy's ``loc`` / ``scale``, the transforms' counters and the collector's ids are not stored: less
    to write per frame, to gather per sample and to checkpoint, and the same batches for the loss.

    Examples:
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> actor, qvalue = make_sac_models(3, Bounded(-torch.ones(1), torch.ones(1), (1,)), num_cells=8)
        >>> keys = replay_keys(make_atq_loss(actor, qvalue, estimator="sac", max_level=2, seed=0))
        >>> len(keys), "observation" in keys, ("next", "truncated") in keys, "loc" in keys
        (7, True, True, False)
    """
    # DDPGLoss lists ("next", "action") among its in_keys, which it computes with the target actor
    keys = [key for key in loss.in_keys if key != ("next", "action")]
    if ("next", "truncated") not in keys:
        keys.append(("next", "truncated"))
    return keys


def make_collector(
    cfg: DictConfig,
    actor,
    frames_done: int = 0,
    device: torch.device | str = "cpu",
    *,
    frames_per_batch: int | None = None,
    total_frames: int | None = None,
    init_random_frames: int | None = None,
):
    """A TorchRL collector of ``actor`` (the collector's policy: :func:`make_exploration_policy`) for
    the frames still owed after ``frames_done`` (a resumed run), with ``collector.init_random_frames``
    of them random; ``num_workers > 1`` gives a MultiSyncCollector with one env process per worker, and
    ``num_envs > 1`` steps that many copies of the env as one batched env in each
    (:func:`~torchrl_atq.recipes.training.envs.make_env`). The envs are seeded by ``seed + frames_done`` (plus
    1000 per worker, plus ``i`` for copy ``i``), so a resumed run reseeds them deterministically.
    ``frames_per_batch``, ``total_frames`` and ``init_random_frames`` override the config's (an
    on-policy learner's batch, whole batches, no random frames). ``None`` when no frame is owed (a run
    stopped during its last batch, resumed for its owed updates and final evaluation)."""
    col = cfg.collector
    total = col.total_frames if total_frames is None else int(total_frames)
    random_frames = col.init_random_frames if init_random_frames is None else int(init_random_frames)
    if frames_done >= total:
        return None
    env_seed = cfg.seed + frames_done

    # an unbounded (Normal) actor's samples are clipped by the env, as CleanRL's ClipAction wrapper
    clip_actions = (cfg.get("algo") or {}).get("distribution") == "normal"

    def env_maker(seed):
        return lambda: make_env(
            cfg.env.name,
            seed=seed,
            max_episode_steps=col.max_episode_steps,
            num_envs=int(col.get("num_envs", 1)),
            clip_actions=clip_actions,
        )

    kwargs = dict(
        frames_per_batch=col.frames_per_batch if frames_per_batch is None else int(frames_per_batch),
        total_frames=total - frames_done,
        init_random_frames=max(0, random_frames - frames_done),
        **collector_devices(device, (cfg.get("replay_buffer") or {}).get("storage", "tensor")),
    )
    if col.num_workers > 1:
        makers = [EnvCreator(env_maker(env_seed + 1000 * i)) for i in range(col.num_workers)]
        return MultiSyncCollector(makers, actor, **kwargs)
    return Collector(env_maker(env_seed)(), actor, **kwargs)


def make_eval_env(cfg: DictConfig, frames_done: int = 0, device: torch.device | str = "cpu"):
    """The online recipe's evaluation env, seeded by ``seed + 10_000 + frames_done``: a
    :class:`~torchrl_atq.recipes.training.evaluation.GymnasiumEvalEnv` (the same returns as a TorchRL env
    rollout, without its per-step tensordict work), feeding the policy on ``device``, with
    ``eval.num_envs`` copies stepped side by side."""
    return GymnasiumEvalEnv(
        cfg.env.name,
        seed=cfg.seed + 10_000 + frames_done,
        max_episode_steps=cfg.collector.max_episode_steps,
        device=device,
        num_envs=int(cfg.eval.get("num_envs", 1)),
    )
