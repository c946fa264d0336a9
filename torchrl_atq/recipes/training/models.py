"""SAC actor / critic factories (TorchRL SAC recipe style) and the ATQ loss factory.

The actor is an MLP -> :class:`~tensordict.nn.NormalParamExtractor` -> :class:`~torchrl.modules.TanhNormal`
bounded by the action spec; the critic an MLP on ``[observation, action]``. Both are built
eagerly from the sizes (no lazy layers), so they can be checkpointed before any forward pass.

Examples:
    >>> import torch
    >>> from torchrl.data import Bounded
    >>> spec = Bounded(-3 * torch.ones(1), 3 * torch.ones(1), (1,))
    >>> actor, qvalue = make_sac_models(4, spec, num_cells=16, depth=2)
    >>> loss = make_atq_loss(actor, qvalue, estimator="atq", max_level=4, base_level=3,
    ...                      num_qvalue_nets=3, seed=0)
    >>> loss.qvalue_network_params.batch_size, loss.estimator
    (torch.Size([3]), 'atq')
"""

from __future__ import annotations

import torch
from tensordict.nn import NormalParamExtractor, TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import MLP, BatchRenorm1d, ProbabilisticActor, TanhModule, TanhNormal, ValueOperator

from torchrl_atq.loss import ATQSACLoss
from torchrl_atq.sac_family import ATQCrossQLoss, ATQEDACLoss, ATQTQCLoss
from torchrl_atq.sampler import SobolNormalSampler

__all__ = [
    "ACTIVATIONS",
    "LOSS_NAMES",
    "actor_term_kwargs",
    "has_native_bf16",
    "deterministic_actor_critic",
    "make_atq_loss",
    "make_deterministic_models",
    "make_sac_models",
    "make_seeded_sampler",
    "network_sizes",
    "resolve_actor_critic_dtype",
]

#: the online recipe's ``loss=`` choices (conf/online/loss/*.yaml)
LOSS_NAMES = ("sac", "crossq", "tqc", "edac")  # edac: the offline recipe's algo=edac

ACTIVATIONS = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "silu": nn.SiLU,
    "leaky_relu": nn.LeakyReLU,
}


def _activation(name: str):
    try:
        return ACTIVATIONS[name]
    except KeyError:
        raise ValueError(f"Unknown activation {name!r}; accepted: {', '.join(map(repr, ACTIVATIONS))}.") from None


def make_sac_models(
    obs_dim: int,
    action_spec,
    *,
    num_cells: int = 256,
    depth: int = 2,
    activation: str = "relu",
    observation_key: str = "observation",
    scale_lb: float = 1e-4,
    critic_num_cells: int | None = None,
    critic_outputs: int = 1,
    critic_batch_renorm_momentum: float | None = None,
    device: torch.device | str = "cpu",
) -> tuple[ProbabilisticActor, ValueOperator]:
    """``(actor, qvalue)`` for SAC: ``depth`` hidden layers of ``num_cells`` units each.

    Args:
        obs_dim: observation size. action_spec: the env's (bounded) action spec; the TanhNormal
            is rescaled to its low/high.
        num_cells, depth, activation: the MLPs (TorchRL's SAC recipe: 256 x 2, ReLU).
        observation_key: the observation entry of the tensordicts.
        scale_lb: lower bound of the policy's scale (NormalParamExtractor's biased softplus).
        critic_num_cells: the critic's hidden width (``None``: ``num_cells``; CrossQ's critics are wider).
        critic_outputs: values per state-action (1; TQC: the number of quantiles).
        critic_batch_renorm_momentum: if given, a :class:`torchrl.modules.BatchRenorm1d` with this
            momentum after each hidden layer of the critic (CrossQ's critics).
        device: where the parameters live.

    One critic is returned; :func:`make_atq_loss` turns it into an ensemble of
    ``num_qvalue_nets`` independently initialised copies (SAC-N for ``N > 1``).
    """
    if not isinstance(num_cells, int) or num_cells < 1 or not isinstance(depth, int) or depth < 1:
        raise ValueError(f"num_cells and depth must be integers >= 1, got {num_cells!r}, {depth!r}.")
    act = _activation(activation)
    action_dim = int(action_spec.shape[-1])
    cells = [num_cells] * depth
    actor_net = nn.Sequential(
        MLP(in_features=obs_dim, out_features=2 * action_dim, num_cells=cells, activation_class=act, device=device),
        NormalParamExtractor(scale_mapping="biased_softplus_1.0", scale_lb=scale_lb),
    )
    low, high = action_spec.space.low, action_spec.space.high
    actor = ProbabilisticActor(
        TensorDictModule(actor_net, in_keys=[observation_key], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=action_spec.to(device),
        distribution_class=TanhNormal,
        distribution_kwargs={"low": low.to(device), "high": high.to(device), "tanh_loc": False},
        return_log_prob=False,
        default_interaction_type="random",
    )
    critic_cells = [critic_num_cells or num_cells] * depth
    norm = {}
    if critic_batch_renorm_momentum is not None:
        norm_kwargs = {"num_features": critic_cells[0], "momentum": float(critic_batch_renorm_momentum)}
        norm = {"norm_class": BatchRenorm1d, "norm_kwargs": norm_kwargs}
    q_net = MLP(
        in_features=obs_dim + action_dim,
        out_features=int(critic_outputs),
        num_cells=critic_cells,
        activation_class=act,
        device=device,
        **norm,
    )
    qvalue = ValueOperator(q_net, in_keys=["action", observation_key])
    return actor, qvalue


def make_deterministic_models(
    obs_dim: int,
    action_spec,
    *,
    num_cells: int = 256,
    depth: int = 2,
    activation: str = "relu",
    device: torch.device | str = "cpu",
) -> tuple[TensorDictSequential, ValueOperator]:
    """``(actor, qvalue)`` for the deterministic-actor algorithms (TD3, DDPG, TD3+BC): an MLP, then a
    tanh onto the action bounds (:class:`~torchrl.modules.TanhModule`, writing ``"action"``), and the
    critic of :func:`make_sac_models` (built first, so a seed gives the critic SAC's initial weights).
    ``actor.spec`` is the action spec the losses and the exploration noise read.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-2 * torch.ones(1), 2 * torch.ones(1), (1,))
        >>> actor, qvalue = make_deterministic_models(3, spec, num_cells=8)
        >>> out = actor(TensorDict({"observation": torch.randn(5, 3)}, [5]))
        >>> out["action"].shape, bool(out["action"].abs().max() <= 2)
        (torch.Size([5, 1]), True)
    """
    _, qvalue = make_sac_models(
        obs_dim, action_spec, num_cells=num_cells, depth=depth, activation=activation, device=device
    )
    mlp = MLP(
        in_features=obs_dim,
        out_features=int(action_spec.shape[-1]),
        num_cells=[num_cells] * depth,
        activation_class=_activation(activation),
        device=device,
    )
    spec = action_spec.to(device)
    actor = TensorDictSequential(
        TensorDictModule(mlp, in_keys=["observation"], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=["action"], spec=spec),
    )
    actor.spec = spec
    return actor, qvalue


def network_sizes(network: dict) -> dict:
    """The MLP keywords of the model factories (``num_cells``, ``depth``, ``activation``) from a recipe's
    ``network`` dict, the one that algorithm modules' ``make_models`` receive.

    Examples:
        >>> network_sizes({"num_cells": 64, "depth": 2, "activation": "relu", "num_qvalue_nets": 2})
        {'num_cells': 64, 'depth': 2, 'activation': 'relu'}
    """
    return {"num_cells": network["num_cells"], "depth": network["depth"], "activation": network["activation"]}


def deterministic_actor_critic(settings, obs_dim: int, action_spec, network: dict, device="cpu"):
    """An algorithm module's ``make_models`` for TD3, DDPG and TD3+BC: :func:`make_deterministic_models`
    sized by the recipe's ``network`` dict (:func:`network_sizes`; ``settings`` are not read)."""
    return make_deterministic_models(obs_dim, action_spec, **network_sizes(network), device=device)


def has_native_bf16(device: torch.device | str) -> bool:
    """Whether ``device`` runs bf16 matmuls natively: a CUDA GPU with bf16 support, or a CPU with
    AMX-BF16 or AVX512-BF16 (read from ``/proc/cpuinfo``; False where it cannot be read). Elsewhere
    bf16 autocast is emulated and slower than float32."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type != "cpu":
        return False
    try:
        with open("/proc/cpuinfo") as f:
            flags = next((line for line in f if line.startswith("flags")), "").split()
    except OSError:
        return False
    return "amx_bf16" in flags or "avx512_bf16" in flags


def resolve_actor_critic_dtype(value: str | None, device: torch.device | str) -> str | None:
    """The recipes' ``loss.actor_critic_dtype``: ``"auto"`` is ``"bfloat16"`` where the device runs it
    natively (:func:`has_native_bf16`) and ``None`` (exact) elsewhere; other values pass through.

    Examples:
        >>> resolve_actor_critic_dtype("float16", "cpu"), resolve_actor_critic_dtype(None, "cpu")
        ('float16', None)
        >>> resolve_actor_critic_dtype("auto", "cpu") in ("bfloat16", None)
        True
    """
    if value == "auto":
        return "bfloat16" if has_native_bf16(device) else None
    return value


def make_seeded_sampler(
    *,
    estimator: str = "atq",
    max_level: int = 10,
    base_level: int | None = None,
    scramble: str = "owen",
    level_decay: float = 1.0,
    seed: int | None = None,
    device: torch.device | str = "cpu",
) -> SobolNormalSampler:
    """The :class:`~torchrl_atq.sampler.SobolNormalSampler` of a recipe's ATQ loss, its random stream
    seeded by ``seed`` (``seed + 7919``: apart from the run's other streams), so that it is
    checkpointed and resumed with the loss.

    The stream is always a CPU generator, whatever ``device`` the loss runs on: the scramble's
    random digits and ``xi`` are drawn on the host and the small point set is copied to the device
    without blocking. So a seed gives the same points on every device, and the saved stream (a CPU
    generator's state) resumes a run, or loads its policy, on any device. ``device`` is kept for
    the callers' signature and does not change the draws.

    Examples:
        >>> s = make_seeded_sampler(max_level=4, base_level=2, seed=0)
        >>> s.estimator, s.max_level, s.base_level
        ('atq', 4, 2)
        >>> make_seeded_sampler(seed=0, device="cuda").generator.device  # no GPU needed to build it
        device(type='cpu')
    """
    generator = None
    if seed is not None:
        generator = torch.Generator().manual_seed(int(seed) + 7919)
    return SobolNormalSampler(
        max_level=max_level,
        base_level=base_level,
        estimator=estimator,
        scramble=scramble,
        level_decay=level_decay,
        generator=generator,
    )


def actor_term_kwargs(
    *,
    actor_critic_call: str = "auto",
    actor_critic_dtype: str | None = None,
    actor_chunk_rows: int | str | None = "auto",
    device: torch.device | str = "cpu",
    **sampler_settings,
) -> dict:
    """The keywords of the shared-point actor term for any ATQ loss of a recipe
    (:class:`~torchrl_atq.actor_term.SharedPointActorTerm`): the :func:`make_seeded_sampler` of
    ``sampler_settings`` (its keywords and defaults: ``estimator``, ``max_level``, ``base_level``,
    ``scramble``, ``level_decay``, ``seed``), the critic-call path, ``actor_critic_dtype`` resolved on
    ``device`` (:func:`resolve_actor_critic_dtype`) and the chunk rows. :func:`make_atq_loss` and the
    offline ATQ-CQL loss both take them from here.

    Examples:
        >>> kw = actor_term_kwargs(max_level=4, base_level=2, seed=0, actor_critic_dtype="auto")
        >>> sorted(kw), kw["sampler"].base_level
        (['actor_chunk_rows', 'actor_critic_call', 'actor_critic_dtype', 'sampler'], 2)
    """
    sampler = make_seeded_sampler(**sampler_settings, device=device)
    return {
        "sampler": sampler,
        "actor_critic_call": actor_critic_call,
        "actor_critic_dtype": resolve_actor_critic_dtype(actor_critic_dtype, device),
        "actor_chunk_rows": actor_chunk_rows,
    }


def make_atq_loss(
    actor,
    qvalue,
    *,
    estimator: str = "atq",
    max_level: int = 10,
    base_level: int | None = None,
    scramble: str = "owen",
    level_decay: float = 1.0,
    num_qvalue_nets: int = 2,
    alpha_init: float = 1.0,
    gamma: float = 0.99,
    seed: int | None = None,
    deactivate_vmap: bool = False,
    actor_critic_call: str = "auto",
    actor_critic_dtype: str | None = None,
    actor_chunk_rows: int | str | None = "auto",
    device: torch.device | str = "cpu",
    loss_name: str = "sac",
    **family_kwargs,
) -> ATQSACLoss:
    """An :class:`~torchrl_atq.loss.ATQSACLoss` (``estimator="sac"`` is exactly TorchRL's SACLoss)
    with a sampler whose random stream is seeded by ``seed`` (so it is checkpointed with the loss);
    ``loss_name="crossq"`` / ``"tqc"`` / ``"edac"``: :class:`~torchrl_atq.sac_family.ATQCrossQLoss` /
    :class:`~torchrl_atq.sac_family.ATQTQCLoss` / :class:`~torchrl_atq.sac_family.ATQEDACLoss` instead,
    ``family_kwargs`` going to that loss (TQC's ``top_quantiles_to_drop_per_net``, EDAC's ``eta``).

    The TD(0) value estimator is set with ``gamma``; ``target_entropy`` is SACLoss's ``"auto"``
    (minus the action dimension). ``deactivate_vmap`` and ``actor_critic_call`` choose how the
    critics are called (see :class:`~torchrl_atq.loss.ATQSACLoss`); they do not change the values.
    ``actor_critic_dtype`` and ``actor_chunk_rows``: precision and chunking of the actor term's critic
    evaluations (see :class:`~torchrl_atq.loss.ATQSACLoss`); ``actor_critic_dtype="auto"`` is
    :func:`resolve_actor_critic_dtype` on ``device``.
    """
    common = {
        **actor_term_kwargs(
            estimator=estimator,
            max_level=max_level,
            base_level=base_level,
            scramble=scramble,
            level_decay=level_decay,
            seed=seed,
            actor_critic_call=actor_critic_call,
            actor_critic_dtype=actor_critic_dtype,
            actor_chunk_rows=actor_chunk_rows,
            device=device,
        ),
        "num_qvalue_nets": num_qvalue_nets,
        "alpha_init": alpha_init,
        "deactivate_vmap": deactivate_vmap,
        **family_kwargs,
    }
    if loss_name == "sac":
        loss = ATQSACLoss(actor, qvalue, loss_function="l2", delay_actor=False, delay_qvalue=True, **common)
    elif loss_name == "crossq":  # no target networks; TorchRL's default loss_function (smooth_l1), as its recipe
        loss = ATQCrossQLoss(actor, qvalue, **common)
    elif loss_name == "tqc":  # TQCLoss fixes its quantile Huber loss; target critics as SAC's
        loss = ATQTQCLoss(actor, qvalue, delay_qvalue=True, **common)
    elif loss_name == "edac":  # SAC-N's settings plus the diversity term (family_kwargs: eta)
        loss = ATQEDACLoss(actor, qvalue, loss_function="l2", delay_actor=False, delay_qvalue=True, **common)
    else:
        raise ValueError(f"loss_name must be one of {', '.join(map(repr, LOSS_NAMES))}, got {loss_name!r}.")
    loss.make_value_estimator(gamma=gamma)
    return loss
