"""The shared-point actor term of every ATQ loss, and the reparameterization it is built on.

ATQ changes only how SAC's actor term ``E_x[alpha log pi(a(x)|s) - V(s, a(x))]`` is estimated, so one
piece serves every TorchRL loss whose actor term is SAC's reparameterized one:
:class:`SharedPointActorTerm` is a mixin placed before the TorchRL loss class
(``class ATQSACLoss(SharedPointActorTerm, SACLoss)``). It owns the point set
(:class:`~torchrl_atq.sampler.SobolNormalSampler`), the reparameterization at the points (Gaussian,
TanhNormal, composite: :func:`reparameterize_leaves_at`), the chunked critic evaluation and
``actor_critic_dtype``, the weighted sum and the diagnostics. A loss supplies only how its critics'
stacked outputs become the actor's value (:meth:`SharedPointActorTerm.actor_value_from_critics`: the
min over critics by default, the mean over critics and quantiles for TQC), the mode the critics are
called in (:meth:`SharedPointActorTerm.actor_critic_mode`: eval mode for CrossQ) and, where its
TorchRL parent differs, the name of its vmap over the critics and its actor metadata.
"""

from __future__ import annotations

import contextlib

import torch
import torch.distributions as D
import torch.utils.checkpoint
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import CompositeDistribution, dispatch
from tensordict.utils import unravel_key
from torch import Tensor
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives.utils import _vmap_func

from torchrl_atq.estimators import check_estimator
from torchrl_atq.sampler import SobolNormalSampler

__all__ = [
    "ACTOR_CRITIC_CALLS",
    "ACTOR_CRITIC_DTYPES",
    "SharedPointActorTerm",
    "action_leaves",
    "action_numel",
    "check_actor_critic_dtype",
    "reparameterize_at",
    "reparameterize_leaves_at",
]

#: accepted values of ``actor_critic_call=`` (every ATQ loss)
ACTOR_CRITIC_CALLS = ("auto", "vmap", "loop")

#: accepted names of ``actor_critic_dtype=`` (every ATQ loss) (``None`` or a ``torch.dtype`` also work)
ACTOR_CRITIC_DTYPES = {"bfloat16": torch.bfloat16, "float16": torch.float16, "float32": torch.float32}

#: rows (points x states) per chunk of the actor term on the CPU with ``actor_chunk_rows="auto"``, for
#: exact and for bf16/fp16 critic evaluations; chosen from ``benchmarks/update_cost.py --chunk-sweep``
#: (docs/results/update_cost.md; 1024-row chunks were slowest in both precisions, one chunk for all rows too at n=1024)
AUTO_CHUNK_ROWS_CPU = 8192
AUTO_CHUNK_ROWS_CPU_LOW_PRECISION = 16384


def check_actor_critic_dtype(value) -> torch.dtype | None:
    """``None`` or the ``torch.dtype`` named by ``value`` (``"bfloat16"``, ``"float16"``, ``"float32"``).

    Examples:
        >>> check_actor_critic_dtype("bfloat16"), check_actor_critic_dtype(None)
        (torch.bfloat16, None)
        >>> check_actor_critic_dtype("int8")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: actor_critic_dtype must be None, 'bfloat16', 'float16', 'float32' or ..., got 'int8'.
    """
    if value is None or (isinstance(value, str) and value.lower() in ("none", "null")):
        return None
    if isinstance(value, str) and value in ACTOR_CRITIC_DTYPES:
        return ACTOR_CRITIC_DTYPES[value]
    if isinstance(value, torch.dtype) and value in ACTOR_CRITIC_DTYPES.values():
        return value
    raise ValueError(
        f"actor_critic_dtype must be None, 'bfloat16', 'float16', 'float32' or the matching torch.dtype, got {value!r}."
    )


def _check_chunk_rows(value) -> int | str | None:
    if value is None or value == "auto":
        return value
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"actor_chunk_rows must be 'auto', None or an integer >= 1, got {value!r}.")
    return value


def _autocast_dtype(device: torch.device, dtype: torch.dtype | None, param_dtype: torch.dtype) -> torch.dtype | None:
    """The autocast dtype for critic evaluations on ``device`` (``None``: no autocast), or a clear error."""
    if dtype is None or dtype == param_dtype:
        return None
    if dtype == torch.float32:
        raise ValueError(
            f"actor_critic_dtype=float32 asks for float32 critic evaluations, but the critics are {param_dtype}: "
            "autocast only lowers precision. Use None (the critics' own dtype) or cast the critics."
        )
    supported = {
        "cpu": (torch.bfloat16, torch.float16),
        "cuda": (torch.float16,)
        + ((torch.bfloat16,) if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else ()),
    }.get(device.type, ())
    if not torch.amp.is_autocast_available(device.type) or dtype not in supported:
        names = ", ".join(str(d).replace("torch.", "") for d in supported) or "none"
        raise ValueError(
            f"actor_critic_dtype={str(dtype).replace('torch.', '')} cannot autocast the critics on device "
            f"{device.type!r} (autocast dtypes there: {names}). Use actor_critic_dtype=None."
        )
    return dtype


def _sum_rightmost(value: Tensor, dims: int) -> Tensor:
    """Sum the ``dims`` rightmost dimensions of ``value`` (none if ``dims <= 0``)."""
    return value.reshape(*value.shape[: value.ndim - dims], -1).sum(-1) if dims > 0 else value


def _leaf_name(key) -> str:
    return repr(key if isinstance(key, str) or len(key) != 1 else key[0])


def _normal_parts(dist: D.Distribution, leaf: tuple[str, ...] = ()):
    """``(loc, scale, base, transforms)`` of a (transformed) Gaussian, or a TypeError naming it."""
    transforms: list[D.Transform] = []
    base = dist
    if isinstance(dist, D.TransformedDistribution):
        transforms = list(dist.transforms)
        base = dist.base_dist
    root = base
    while isinstance(root, D.Independent):
        root = root.base_dist
    if not isinstance(root, D.Normal):
        inner = "" if root is dist else f" (whose base distribution is {type(root).__name__})"
        where = f"leaf {_leaf_name(leaf)} of the actor's CompositeDistribution" if leaf else "actor's distribution"
        raise TypeError(
            f"The ATQ actor term cannot reparameterize the {where}, {type(dist).__name__}{inner}, "
            "at shared normal points: it needs a Gaussian, possibly squashed, i.e. "
            "torch.distributions.Normal, Independent(Normal) (torchrl IndependentNormal), or a "
            "TransformedDistribution of one (torchrl TanhNormal, any low/high)"
            + (", in every leaf of a tensordict.nn.CompositeDistribution" if leaf else "")
            + ". Use estimator='sac' for other distributions."
        )
    return root.loc, root.scale, base, transforms


def action_leaves(dist: D.Distribution) -> list[tuple[tuple[str, ...], D.Distribution]]:
    """The Gaussian leaves of the actor's distribution, in the order the shared points are split in.

    A plain (possibly squashed) Gaussian is one leaf with the empty key ``()`` (the action itself).
    A :class:`tensordict.nn.CompositeDistribution` gives one leaf per component, keyed by the path
    its sample is written to (relative to the action key), sorted by that path: the first
    ``numel(leaf 0)`` coordinates of a point go to the first leaf, and so on. A leaf that is not a
    Normal / IndependentNormal / TanhNormal raises a TypeError naming it.

    Examples:
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import CompositeDistribution
        >>> from torchrl.modules import IndependentNormal, TanhNormal
        >>> params = TensorDict({"steer": {"loc": torch.zeros(5, 1), "scale": torch.ones(5, 1)},
        ...                      "gas": {"loc": torch.zeros(5, 2), "scale": torch.ones(5, 2)}}, [5])
        >>> dist = CompositeDistribution(params, {"steer": TanhNormal, "gas": IndependentNormal})
        >>> [key for key, _ in action_leaves(dist)]
        [('gas',), ('steer',)]
    """
    if isinstance(dist, CompositeDistribution):
        leaves = sorted(
            (((key,) if isinstance(key, str) else tuple(key), leaf) for key, leaf in dist.dists.items()),
            key=lambda item: item[0],
        )
    else:
        leaves = [((), dist)]
    for key, leaf in leaves:
        _normal_parts(leaf, key)
    return leaves


def action_numel(dist: D.Distribution, batch_ndim: int) -> int:
    """Number of action elements per state: the dimension of the shared normal points."""
    return sum(_normal_parts(leaf, key)[0].shape[batch_ndim:].numel() for key, leaf in action_leaves(dist))


def _reparameterize_leaf(dist: D.Distribution, leaf: tuple[str, ...], x: Tensor, batch_ndim: int):
    loc, scale, base, transforms = _normal_parts(dist, leaf)
    event_shape = loc.shape[batch_ndim:]
    x = x.to(loc.dtype).reshape(x.shape[0], *([1] * batch_ndim), *event_shape)
    pre = loc + scale * x
    log_prob = base.log_prob(pre)
    event_dim = len(dist.event_shape)
    log_prob = _sum_rightmost(log_prob, event_dim - len(base.event_shape))
    y = pre
    for t in transforms:
        y_next = t(y)
        log_prob = log_prob - _sum_rightmost(t.log_abs_det_jacobian(y, y_next), event_dim - t.domain.event_dim)
        y = y_next
    # one log-prob per state, as SACLoss aggregates them: a plain Normal scores each element
    return y, _sum_rightmost(log_prob, log_prob.ndim - 1 - batch_ndim)


def reparameterize_leaves_at(
    dist: D.Distribution, noise: Tensor, batch_ndim: int
) -> tuple[dict[tuple[str, ...], Tensor], Tensor]:
    """:func:`reparameterize_at` leaf by leaf: ``({leaf key: action}, log_prob)``.

    ``noise [n, d]`` is split across the :func:`action_leaves` in their order (``d`` the total
    number of action elements); each leaf's action is ``[n, *batch, *leaf_shape]`` and the
    log-probability ``[n, *batch]`` is the sum over leaves (each leaf's summed over its elements),
    which is how SACLoss aggregates a composite log-probability (``compute_rsample_log_prob``
    under ``set_composite_lp_aggregate(True)``, whatever the global setting).

    Examples:
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import CompositeDistribution
        >>> from torchrl.modules import IndependentNormal, TanhNormal
        >>> params = TensorDict(batch_size=[5])  # a 1-d TanhNormal leaf and a 2-d Normal leaf
        >>> params["steer"] = {"loc": torch.zeros(5, 1), "scale": torch.ones(5, 1)}
        >>> params["gas"] = {"loc": torch.zeros(5, 2), "scale": torch.ones(5, 2)}
        >>> dist = CompositeDistribution(params, {"steer": TanhNormal, "gas": IndependentNormal})
        >>> actions, log_prob = reparameterize_leaves_at(dist, torch.randn(4, 3), batch_ndim=1)
        >>> {key: tuple(a.shape) for key, a in actions.items()}, log_prob.shape
        ({('gas',): (4, 5, 2), ('steer',): (4, 5, 1)}, torch.Size([4, 5]))
    """
    leaves = action_leaves(dist)
    sizes = [_normal_parts(leaf, key)[0].shape[batch_ndim:].numel() for key, leaf in leaves]
    n = noise.shape[0]
    noise = noise.reshape(n, -1)
    if noise.shape[1] != sum(sizes):
        shapes = ", ".join(
            f"{_leaf_name(key) + ': ' if key else ''}{tuple(_normal_parts(leaf, key)[0].shape[batch_ndim:])}"
            for key, leaf in leaves
        )
        raise ValueError(
            f"noise has {noise.shape[1]} dims per point but the actor's actions have {sum(sizes)} elements "
            f"(shape {shapes})."
        )
    actions, log_prob, start = {}, 0.0, 0
    for (key, leaf), size in zip(leaves, sizes, strict=True):
        actions[key], leaf_log_prob = _reparameterize_leaf(leaf, key, noise[:, start : start + size], batch_ndim)
        log_prob = log_prob + leaf_log_prob
        start += size
    return actions, log_prob


def reparameterize_at(dist: D.Distribution, noise: Tensor, batch_ndim: int) -> tuple[Tensor | TensorDictBase, Tensor]:
    """Actions ``a_ij = T(loc_j + scale_j x_i)`` and their log-probabilities at given normals.

    Args:
        dist: the actor's distribution for a batch of states (a Gaussian or a transformed one,
            or a :class:`tensordict.nn.CompositeDistribution` of those: see
            :func:`reparameterize_leaves_at`).
        noise: ``[n, d]`` standard normal points shared by every state (``d`` the number of
            elements of one action, all leaves together).
        batch_ndim: number of batch dimensions of ``dist`` (those of the states' tensordict).

    Returns:
        ``(action [n, *batch, *action_shape], log_prob [n, *batch])``; for a composite
        distribution the action is a TensorDict ``[n, *batch]`` keyed like the distribution's
        samples. The log-probability is computed from the pre-image (the way
        ``TanhNormal.rsample_and_log_prob`` does), never by inverting a saturated tanh.

    Examples:
        >>> from torchrl.modules import TanhNormal
        >>> dist = TanhNormal(torch.zeros(5, 2), torch.ones(5, 2), low=-3.0, high=3.0)
        >>> action, log_prob = reparameterize_at(dist, torch.randn(4, 2), batch_ndim=1)
        >>> action.shape, log_prob.shape, bool(action.abs().max() <= 3)
        (torch.Size([4, 5, 2]), torch.Size([4, 5]), True)
    """
    actions, log_prob = reparameterize_leaves_at(dist, noise, batch_ndim)
    if not isinstance(dist, CompositeDistribution):
        return actions[()], log_prob
    return TensorDict(actions, batch_size=log_prob.shape), log_prob


class SharedPointActorTerm:
    r"""The shared-point actor term of the ATQ losses: a mixin placed before a TorchRL loss class.

    For each update the sampler draws ``n`` normal points ``x_i`` with weights ``w_i`` (the ATQ
    estimator of eq. 9 of the paper by default) shared by the whole batch, and the actor term is

    .. math::

        L_\pi = \sum_i w_i \, \frac{1}{N} \sum_j \big(\alpha \log\pi(a_{ij}|s_j) - V(s_j, a_{ij})\big),
        \qquad a_{ij} = T(\mu_j + \sigma_j x_i),

    with ``T`` the actor's squashing and ``V`` the value the loss gives the actor
    (:meth:`actor_value_from_critics`: ``min_k Q_k`` by default). The weighted log-probability
    ``sum_i w_i log pi(a_ij|s_j)`` feeds the alpha loss and the entropy output. Each critic is
    called once on the whole ``[n, N]`` batch (the loss's vmap over the ensemble, or one call per
    critic: ``actor_critic_call``), in chunks of ``actor_chunk_rows`` rows, under
    ``actor_critic_dtype`` autocast; points with zero weight are never evaluated.
    ``estimator="sac"`` calls the TorchRL parent's own actor term (one sample per state).

    The keyword arguments below are taken by every ATQ loss; all others go to the TorchRL loss.

    Keyword Args:
        estimator (str): ``"atq"`` (default), ``"atq_mc"``, ``"qmc"``, ``"mc"``,
            ``"stochastic_qmc"`` or ``"sac"`` (see :mod:`torchrl_atq.estimators`). Ignored if a
            ``sampler`` is given (its estimator is used).
        max_level (int): ``M`` (default 10). base_level (int, optional): initial ``b``
            (default ``M - 1``). scramble (str): default ``"owen"``. level_decay (float): default 1.
        sampler (SobolNormalSampler, optional): a sampler to share (e.g. with a
            :class:`~torchrl_atq.scheduler.BaseLevelScheduler` built before the loss).
        actor_critic_call (str): ``"vmap"``, ``"loop"`` or ``"auto"`` (see
            :class:`~torchrl_atq.loss.ATQSACLoss`).
        actor_critic_dtype (torch.dtype or str, optional): precision of the critic evaluations of
            the actor term (``None``: exact).
        actor_chunk_rows (int, "auto" or None): rows per chunk of those evaluations.
        diagnostic_out_keys (bool): if ``True``, :attr:`out_keys` end with :attr:`DIAGNOSTIC_KEYS`.

    Examples:
        An ATQ loss for a SAC variant that gives the actor the mean of its critics (a sketch of how
        :class:`~torchrl_atq.sac_family.ATQTQCLoss` is built):

        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule, NormalParamExtractor
        >>> from torchrl.data import Bounded
        >>> from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
        >>> from torchrl.objectives import SACLoss
        >>> class MeanCriticATQLoss(SharedPointActorTerm, SACLoss):
        ...     def actor_value_from_critics(self, state_action_value):
        ...         return state_action_value.mean(0).squeeze(-1)  # [critics, points, batch, 1] -> [points, batch]
        >>> spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
        >>> actor = ProbabilisticActor(
        ...     TensorDictModule(nn.Sequential(MLP(in_features=3, out_features=4, num_cells=[16]),
        ...                                    NormalParamExtractor()), ["observation"], ["loc", "scale"]),
        ...     in_keys=["loc", "scale"], spec=spec, distribution_class=TanhNormal)
        >>> qvalue = ValueOperator(MLP(in_features=5, out_features=1, num_cells=[16]),
        ...                        in_keys=["observation", "action"])
        >>> loss = MeanCriticATQLoss(actor, qvalue, max_level=4, base_level=2)
        >>> data = TensorDict({"observation": torch.randn(8, 3), "action": spec.rand((8,)),
        ...     ("next", "done"): torch.zeros(8, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(8, 1, dtype=torch.bool),
        ...     ("next", "reward"): torch.randn(8, 1), ("next", "observation"): torch.randn(8, 3)}, [8])
        >>> out = loss(data)
        >>> out["loss_actor"].shape, int(out["num_points"]) >= 4  # at least the 2^b base points
        (torch.Size([]), True)
    """

    #: the diagnostics written to ``loss(td)``'s output (not in :attr:`out_keys` unless asked for)
    DIAGNOSTIC_KEYS = ("num_points", "base_level", "xi")
    #: ``(noise [n, dim], weight [n])`` to read instead of drawing from :attr:`sampler`: static
    #: tensors that :class:`~torchrl_atq.recipes.training.update.CudaGraphUpdate` refills outside the graph
    #: before every update. ``None`` (default): the actor term draws its own points.
    external_points = None
    #: largest ensemble for which ``actor_critic_call="auto"`` loops over critics on an accelerator
    auto_loop_max_critics = 4
    #: the attribute of the TorchRL loss that calls every critic (stacked parameters) on one input
    critics_vmap_attr = "_vmap_qnetworkN0"
    #: whether the TorchRL parent's actor term applies prioritized-replay weights (SAC, TQC: yes)
    actor_uses_priority_weights = True
    #: whether the critics get the ``[points, *batch]`` rows flattened to one batch dimension (CrossQ:
    #: BatchRenorm1d reads dimension 1 as its features)
    actor_critic_flat_rows = False

    def __init__(
        self,
        *args,
        estimator: str | None = None,
        max_level: int = 10,
        base_level: int | None = None,
        scramble: str = "owen",
        level_decay: float = 1.0,
        sampler: SobolNormalSampler | None = None,
        actor_critic_call: str = "auto",
        actor_critic_dtype: torch.dtype | str | None = None,
        actor_chunk_rows: int | str | None = "auto",
        diagnostic_out_keys: bool = False,
        **kwargs,
    ) -> None:
        if not isinstance(diagnostic_out_keys, bool):
            raise TypeError(f"diagnostic_out_keys must be True or False, got {diagnostic_out_keys!r}.")
        actor_critic_dtype = check_actor_critic_dtype(actor_critic_dtype)
        actor_chunk_rows = _check_chunk_rows(actor_chunk_rows)
        if actor_critic_call not in ACTOR_CRITIC_CALLS:
            raise ValueError(f"actor_critic_call must be 'auto', 'vmap' or 'loop', got {actor_critic_call!r}.")
        if sampler is None:
            sampler = SobolNormalSampler(
                max_level=max_level,
                base_level=base_level,
                estimator=check_estimator(estimator or "atq"),
                scramble=scramble,
                level_decay=level_decay,
            )
        elif not isinstance(sampler, SobolNormalSampler):
            raise TypeError(f"sampler must be a SobolNormalSampler, got {type(sampler).__name__}.")
        elif estimator is not None and check_estimator(estimator) != sampler.estimator:
            raise ValueError(
                f"estimator={estimator!r} conflicts with the given sampler's estimator={sampler.estimator!r}."
            )
        super().__init__(*args, **kwargs)
        self.sampler = sampler
        self._actor_critic_call = "loop" if self.deactivate_vmap else actor_critic_call
        self.actor_critic_dtype = actor_critic_dtype
        self.actor_chunk_rows = actor_chunk_rows
        if diagnostic_out_keys:
            self.out_keys = [*self.out_keys, *self.DIAGNOSTIC_KEYS]

    # ------------------------------------------------------------------ what each loss supplies
    def actor_value_from_critics(self, state_action_value: Tensor) -> Tensor:
        """The actor's value from the critics' stacked outputs ``[critics, points, *batch, ...]``:
        ``[points, *batch]``. Default: the min over critics (SAC, CrossQ, CQL)."""
        return state_action_value.min(0)[0].squeeze(-1)

    def actor_critic_mode(self):
        """A context manager around the critic calls of the actor term (default: none; CrossQ: eval mode)."""
        return contextlib.nullcontext()

    def actor_metadata(self, weighted_log_prob: Tensor) -> dict[str, Tensor]:
        """The metadata the TorchRL parent's ``actor_loss`` returns, from the weighted log-probability."""
        return {"log_prob": weighted_log_prob}

    # ------------------------------------------------------------------ shared machinery
    @property
    def actor_critic_call(self) -> str:
        """The resolved critic-call path of the actor term: ``"vmap"`` or ``"loop"``."""
        if self._actor_critic_call != "auto":
            return self._actor_critic_call
        if torch.compiler.is_compiling():  # traced as functional calls, with the point count dynamic
            return "loop"
        on_cpu = self.log_alpha.device.type == "cpu"
        return "loop" if on_cpu or self.num_qvalue_nets <= self.auto_loop_max_critics else "vmap"

    @property
    def resolved_chunk_rows(self) -> int | None:
        """Rows per chunk of the actor term on the critics' current device (``None``: one chunk)."""
        if self.actor_chunk_rows == "auto":
            if self.log_alpha.device.type != "cpu":
                return None
            return AUTO_CHUNK_ROWS_CPU if self.actor_critic_dtype is None else AUTO_CHUNK_ROWS_CPU_LOW_PRECISION
        return self.actor_chunk_rows

    def _make_vmap(self):
        super()._make_vmap()
        # one call per critic on the whole [n, N] batch (rebuilt with the loss's own vmap settings)
        self._loop_qnetworkN0 = _vmap_func(
            self.qvalue_network, (None, 0), randomness=self.vmap_randomness, pseudo_vmap=True
        )

    def _critics_one_by_one(self, td_q: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
        """The ``"loop"`` path inside a compiled graph: one ``torch.func.functional_call`` per critic
        with its slice of the stacked ``params``, returning ``state_action_value [critics, *rows, ...]``
        as the eager loop does. Dynamo traces it with the point count as a dynamic size; TorchRL's
        per-critic parameter swap of the eager loop recompiles on every call, and the vmap over the
        critics fixes the point count in each graph (one graph per count, up to the recompile limit)."""
        key = self.tensor_keys.state_action_value
        values = [
            torch.func.functional_call(
                self.qvalue_network, dict(params[i].flatten_keys(".").items()), (td_q.copy(),)
            ).get(key)
            for i in range(params.shape[0])
        ]
        return TensorDict({key: torch.stack(values)}, batch_size=[len(values), *td_q.batch_size])

    @property
    def estimator(self) -> str:
        """The estimator kind of the actor term (the sampler's)."""
        return self.sampler.estimator

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td_out = super().forward(tensordict)
        as_tensors = self.reduction != "none"
        device = self.log_alpha.device if as_tensors else None
        stats = self._draw_stats(record_sac_draw=torch.compiler.is_compiling(), device=device)
        if as_tensors:
            for key, value in stats.items():
                td_out.set(key, value)
        elif self.scalar_output_mode == "non_tensor":
            for key, value in stats.items():
                td_out.set_non_tensor(key, value)
        return td_out

    @torch.compiler.disable
    def _draw_stats(self, record_sac_draw: bool = False, device=None) -> dict:
        # outside a compiled graph, once, at the end of the forward: the draw's integers change every
        # update and would be guarded on (so they leave as tensors when a device is given), and a graph
        # break inside the actor term splits every frame around it (a compiled estimator="sac" actor
        # term leaves its one-sample draw to record here)
        sampler = self.sampler
        if record_sac_draw and sampler.estimator == "sac":
            sampler.record_draw(None, 1, 1)
        stats = {
            "num_points": float(sampler.last_num_evaluated),
            "base_level": float(sampler.effective_base_level),
            "xi": float(sampler.last_xi or 0),
        }
        if device is None:
            return stats
        # a fill on the device, not a tensor made on the host and copied (no host-to-device copy)
        return {key: torch.full((), value, device=device) for key, value in stats.items()}

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict[str, Tensor]]:
        if self.sampler.estimator == "sac":
            if not torch.compiler.is_compiling():  # compiled, forward records it after the graph
                self.sampler.record_draw(None, 1, 1)
            return super().actor_loss(tensordict)
        weights = self._maybe_get_priority_weight(tensordict) if self.actor_uses_priority_weights else None
        with (
            set_exploration_type(ExplorationType.RANDOM),
            self.actor_network_params.to_module(self.actor_network, preserve_module_state=False),
        ):
            dist = self.actor_network.get_dist(tensordict)
        batch_ndim = tensordict.ndim
        first_key, first_leaf = action_leaves(dist)[0]  # validates every leaf (TypeError naming it)
        loc = _normal_parts(first_leaf, first_key)[0]
        if self.external_points is not None:  # drawn outside a CUDA graph (CudaGraphUpdate)
            noise, point_weight = self.external_points
        else:
            dim = action_numel(dist, batch_ndim)
            noise, point_weight = self.sampler.sample(dim, device=loc.device, dtype=loc.dtype)
        n = noise.shape[0]
        per_chunk = self._points_per_chunk(n, tensordict)
        if per_chunk >= n or not torch.is_grad_enabled():
            leaf_actions, log_prob = reparameterize_leaves_at(dist, noise, batch_ndim)
            value = self.actor_value(tensordict, self._keyed_actions(leaf_actions))
            if log_prob.shape != value.shape:
                raise RuntimeError(f"Losses shape mismatch: {log_prob.shape} and {value.shape}")
            loss_actor, weighted_log_prob = self._weighted_terms(point_weight, log_prob, value, batch_ndim)
        else:
            # chunk by chunk: the critics' values and dV/da without a graph, then the actor side
            # (actions, log-probs, the linearised value) under activation checkpointing, so neither
            # the critics' nor the actor side's [n, N] activations are kept for the backward pass
            loss_actor, weighted_log_prob = 0.0, 0.0
            for start in range(0, n, per_chunk):
                x, w = noise[start : start + per_chunk], point_weight[start : start + per_chunk]
                with torch.no_grad():
                    chunk_actions = self._keyed_actions(reparameterize_leaves_at(dist, x, batch_ndim)[0])
                value, grads = self._value_and_action_grad(tensordict, chunk_actions, need_grad=True)
                keys = list(grads)

                def chunk_terms(x, w, value, *grads, keys=keys):
                    leaf_actions, log_prob = reparameterize_leaves_at(dist, x, batch_ndim)
                    actions = self._keyed_actions(leaf_actions)
                    value = _linearised(
                        value, {k: actions[k] for k in keys}, dict(zip(keys, grads, strict=True)), batch_ndim
                    )
                    return self._weighted_terms(w, log_prob, value, batch_ndim)

                terms = torch.utils.checkpoint.checkpoint(
                    chunk_terms, x, w, value, *(grads[k] for k in keys), use_reentrant=False
                )
                loss_actor, weighted_log_prob = loss_actor + terms[0], weighted_log_prob + terms[1]
        loss_actor = self._reduce_loss(loss_actor, tensordict=tensordict, weights=weights)
        return loss_actor, self.actor_metadata(weighted_log_prob)

    def _keyed_actions(self, leaf_actions: dict) -> dict:
        """``{leaf: action}`` keyed as the critics read them: a composite actor's leaves sit under the
        action key, as SACLoss writes its sample."""
        action_key = self.tensor_keys.action
        prefix = (action_key,) if isinstance(action_key, str) else tuple(action_key)
        return {unravel_key(prefix + leaf) if leaf else action_key: a for leaf, a in leaf_actions.items()}

    def _weighted_terms(self, point_weight: Tensor, log_prob: Tensor, value: Tensor, batch_ndim: int):
        """Per-state ``sum_i w_i (alpha log pi - value)`` and ``sum_i w_i log pi`` (detached)."""
        w = point_weight.reshape(point_weight.shape[0], *([1] * batch_ndim))
        return (w * (self._alpha * log_prob - value)).sum(0), (w * log_prob.detach()).sum(0)

    def _points_per_chunk(self, n: int, tensordict: TensorDictBase) -> int:
        chunk_rows = self.resolved_chunk_rows
        return n if chunk_rows is None else max(1, chunk_rows // max(tensordict.numel(), 1))

    def _evaluate_value(self, tensordict: TensorDictBase, actions: dict) -> Tensor:
        """The actor's value on the ``[c, *batch]`` rows of ``actions`` (one critic call per critic or
        the loss's vmap, in :meth:`actor_critic_mode`, under ``actor_critic_dtype`` autocast), in the
        actions' dtype."""
        first = next(iter(actions.values()))
        params = self.qvalue_network_params.detach()  # as the TorchRL actor terms (views, no copy)
        cast = _autocast_dtype(first.device, self.actor_critic_dtype, next(iter(params.values(True, True))).dtype)
        if self.actor_critic_call == "vmap":
            call = getattr(self, self.critics_vmap_attr)
        else:
            call = self._critics_one_by_one if torch.compiler.is_compiling() else self._loop_qnetworkN0
        rows = (first.shape[0], *tensordict.shape)
        td_q = tensordict.select(*self.qvalue_network.in_keys, strict=False).expand(*rows)
        for key, value in actions.items():
            td_q.set(key, value)
        if self.actor_critic_flat_rows:
            td_q = td_q.reshape(-1)
        # None: no autocast context at all, so a caller's own autocast applies as it does in SACLoss
        with (
            self.actor_critic_mode(),
            torch.autocast(first.device.type, dtype=cast) if cast is not None else contextlib.nullcontext(),
        ):
            td_q = call(td_q, params)
        value = td_q.get(self.tensor_keys.state_action_value)  # [critics, *rows, ...]
        if self.actor_critic_flat_rows:
            value = value.reshape(value.shape[0], *rows, *value.shape[2:])
        return self.actor_value_from_critics(value).to(first.dtype)

    def _value_and_action_grad(self, tensordict: TensorDictBase, actions: dict, need_grad: bool):
        """``(value [c, *batch], {key: dV/da})`` of one chunk of rows, without a graph (``{}`` if not
        ``need_grad``): the critics' activations are freed when this returns."""
        chunk = {key: a.detach().requires_grad_(need_grad) for key, a in actions.items()}
        with torch.enable_grad() if need_grad else torch.no_grad():
            q = self._evaluate_value(tensordict, chunk)
            grads = (
                dict(zip(chunk, torch.autograd.grad(q.sum(), list(chunk.values())), strict=True)) if need_grad else {}
            )
        return q.detach(), grads

    def actor_value(self, tensordict: TensorDictBase, actions: dict) -> Tensor:
        """The actor's value (:meth:`actor_value_from_critics`) on the ``[n, *batch]`` rows of the actor term.

        Args:
            tensordict: the states' tensordict (batch shape ``[*batch]``).
            actions: ``{action key: tensor [n, *batch, *action_shape]}`` (one entry per action
                leaf; the critics' other inputs are read from ``tensordict``).

        Returns:
            ``value [n, *batch]`` in the actions' dtype, differentiable with respect to the actions
            (the critics' parameters are detached, as in the TorchRL losses). Evaluated in chunks of
            :attr:`resolved_chunk_rows` rows and under ``actor_critic_dtype`` autocast.
        """
        first = next(iter(actions.values()))
        n = first.shape[0]
        per_chunk = self._points_per_chunk(n, tensordict)
        if per_chunk >= n:  # one call, differentiated by autograd like the TorchRL losses
            return self._evaluate_value(tensordict, actions)
        need_grad = torch.is_grad_enabled() and any(a.requires_grad for a in actions.values())
        values, grads = [], {key: [] for key in actions}
        for start in range(0, n, per_chunk):
            chunk = {key: a[start : start + per_chunk] for key, a in actions.items()}
            q, g = self._value_and_action_grad(tensordict, chunk, need_grad)
            values.append(q)
            for key, value in g.items():
                grads[key].append(value)
        value = torch.cat(values)
        if not need_grad:
            return value
        return _linearised(value, actions, {key: torch.cat(g) for key, g in grads.items()}, tensordict.ndim)


def _linearised(value: Tensor, actions: dict, grads: dict, batch_ndim: int) -> Tensor:
    """``value + sum_k <a_k - sg(a_k), g_k>``: each row's value depends on its own action only, so this
    has the exact value and the exact gradient w.r.t. the actions, without the critics' graph."""
    for key, a in actions.items():
        inner = (a - a.detach()) * grads[key]
        value = value + (inner.sum(tuple(range(1 + batch_ndim, inner.ndim))) if inner.ndim > 1 + batch_ndim else inner)
    return value
