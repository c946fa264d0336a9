"""ATQSACLoss: TorchRL's SACLoss with a shared-point (ATQ / QMC / MC) policy-gradient estimator."""
from __future__ import annotations

import torch
import torch.distributions as D
from tensordict import TensorDictBase
from tensordict.nn import dispatch
from torch import Tensor
from torch.distributions.utils import _sum_rightmost
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SACLoss
from torchrl.objectives.utils import _vmap_func

from torchrl_atq.estimators import check_estimator
from torchrl_atq.sampler import SobolNormalSampler

__all__ = ["ACTOR_CRITIC_CALLS", "ATQSACLoss", "reparameterize_at"]

#: accepted values of ``ATQSACLoss(actor_critic_call=...)``
ACTOR_CRITIC_CALLS = ("auto", "vmap", "loop")


def _normal_parts(dist: D.Distribution):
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
        raise TypeError(
            f"ATQSACLoss cannot reparameterize the actor's distribution {type(dist).__name__}{inner} "
            "at shared normal points: it needs a Gaussian, possibly squashed, i.e. "
            "torch.distributions.Normal, Independent(Normal) (torchrl IndependentNormal), or a "
            "TransformedDistribution of one (torchrl TanhNormal, any low/high). "
            "Use estimator='sac' for other distributions."
        )
    return root.loc, root.scale, base, transforms


def reparameterize_at(dist: D.Distribution, noise: Tensor, batch_ndim: int) -> tuple[Tensor, Tensor]:
    """Actions ``a_ij = T(loc_j + scale_j x_i)`` and their log-probabilities at given normals.

    Args:
        dist: the actor's distribution for a batch of states (a Gaussian or a transformed one).
        noise: ``[n, d]`` standard normal points shared by every state (``d`` the number of
            elements of one action).
        batch_ndim: number of batch dimensions of ``dist`` (those of the states' tensordict).

    Returns:
        ``(action [n, *batch, *action_shape], log_prob [n, *batch])``. The log-probability is
        computed from the pre-image (the way ``TanhNormal.rsample_and_log_prob`` does), never by
        inverting a saturated tanh.

    Examples:
        >>> from torchrl.modules import TanhNormal
        >>> dist = TanhNormal(torch.zeros(5, 2), torch.ones(5, 2), low=-3.0, high=3.0)
        >>> action, log_prob = reparameterize_at(dist, torch.randn(4, 2), batch_ndim=1)
        >>> action.shape, log_prob.shape, bool(action.abs().max() <= 3)
        (torch.Size([4, 5, 2]), torch.Size([4, 5]), True)
    """
    loc, scale, base, transforms = _normal_parts(dist)
    event_shape = loc.shape[batch_ndim:]
    n = noise.shape[0]
    if noise.shape[1:].numel() != event_shape.numel():
        raise ValueError(
            f"noise has {noise.shape[1:].numel()} dims per point but the actor's actions have "
            f"shape {tuple(event_shape)}."
        )
    x = noise.reshape(n, *([1] * batch_ndim), *event_shape)
    pre = loc + scale * x
    log_prob = base.log_prob(pre)
    event_dim = len(dist.event_shape)
    log_prob = _sum_rightmost(log_prob, event_dim - len(base.event_shape))
    y = pre
    for t in transforms:
        y_next = t(y)
        log_prob = log_prob - _sum_rightmost(t.log_abs_det_jacobian(y, y_next), event_dim - t.domain.event_dim)
        y = y_next
    # a plain Normal actor scores each action element: sum them (SAC needs one log-prob per state)
    while log_prob.ndim > 1 + batch_ndim:
        log_prob = log_prob.sum(-1)
    return y, log_prob


class ATQSACLoss(SACLoss):
    r"""SAC loss whose actor term is a weighted sum over points shared by the whole batch.

    A drop-in replacement for :class:`torchrl.objectives.SACLoss`: same constructor arguments,
    keys, value estimators, reductions and outputs; only the actor term changes. For each update
    the sampler draws ``n`` normal points ``x_i`` with weights ``w_i`` (the ATQ estimator of
    eq. 9 of the paper by default), and

    .. math::

        L_\pi = \sum_i w_i \, \frac{1}{N} \sum_j \big(\alpha \log\pi(a_{ij}|s_j)
                - \min_k Q_k(s_j, a_{ij})\big), \qquad a_{ij} = T(\mu_j + \sigma_j x_i),

    with ``T`` the actor's squashing (tanh and the rescale to its low/high). The weighted
    log-probability ``sum_i w_i log pi(a_ij|s_j)`` feeds the alpha loss and the entropy output.
    Each critic is called once on the whole ``[n, N]`` batch (SACLoss's vmap over the ensemble,
    or one call per critic: ``actor_critic_call``); points with zero weight are never evaluated.
    ``estimator="sac"`` is exactly SACLoss (one independent sample per state).

    Args:
        actor_network, qvalue_network, value_network: as for :class:`~torchrl.objectives.SACLoss`.

    Keyword Args:
        estimator (str): ``"atq"`` (default), ``"atq_mc"``, ``"qmc"``, ``"mc"``,
            ``"stochastic_qmc"`` or ``"sac"`` (see :mod:`torchrl_atq.estimators`). Ignored if a
            ``sampler`` is given (its estimator is used).
        max_level (int): ``M`` (default 10). base_level (int, optional): initial ``b``
            (default ``M - 1``). scramble (str): default ``"owen"``. level_decay (float): default 1.
        sampler (SobolNormalSampler, optional): a sampler to share (e.g. with a
            :class:`~torchrl_atq.scheduler.BaseLevelScheduler` built before the loss).
        actor_critic_call (str): how the actor term calls the critic ensemble on the ``[n, N]``
            batch: ``"vmap"`` (SACLoss's vmap over the ensemble), ``"loop"`` (one call per critic,
            TorchRL's pseudo-vmap) or ``"auto"`` (default: ``"loop"`` when the critics live on the
            CPU or number at most ``auto_loop_max_critics``, ``"vmap"`` otherwise;
            ``deactivate_vmap=True`` always loops). Both give the same values; on a 2-core CPU the
            loop measured 1.4-2.9x faster at n >= 16 for 2 and for 10 critics
            (``benchmarks/update_cost.py``, docs/RESULTS.md). Either way the points are never
            looped over.
        **kwargs: every other keyword of :class:`~torchrl.objectives.SACLoss`
            (``num_qvalue_nets``, ``deactivate_vmap``, ``reduction``, ``alpha_init``, ...).

    Outputs, in addition to SACLoss's: ``num_points`` (points evaluated for this actor term),
    ``base_level`` and ``xi`` (0 for one-level estimators).

    Examples:
        >>> import torch
        >>> from torch import nn
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule, NormalParamExtractor
        >>> from torchrl.data import Bounded
        >>> from torchrl.modules import ProbabilisticActor, TanhNormal, ValueOperator, MLP
        >>> n_obs, n_act = 3, 2
        >>> spec = Bounded(-torch.ones(n_act), torch.ones(n_act), (n_act,))
        >>> net = nn.Sequential(MLP(in_features=n_obs, out_features=2 * n_act, num_cells=[32]),
        ...                     NormalParamExtractor())
        >>> actor = ProbabilisticActor(TensorDictModule(net, ["observation"], ["loc", "scale"]),
        ...     in_keys=["loc", "scale"], spec=spec, distribution_class=TanhNormal)
        >>> class Q(nn.Module):
        ...     def __init__(self):
        ...         super().__init__()
        ...         self.mlp = MLP(in_features=n_obs + n_act, out_features=1, num_cells=[32])
        ...     def forward(self, obs, act):
        ...         return self.mlp(torch.cat([obs, act], -1))
        >>> qvalue = ValueOperator(Q(), in_keys=["observation", "action"])
        >>> loss = ATQSACLoss(actor, qvalue, max_level=6, base_level=4)
        >>> batch = 16
        >>> data = TensorDict({
        ...     "observation": torch.randn(batch, n_obs), "action": spec.rand((batch,)),
        ...     ("next", "done"): torch.zeros(batch, 1, dtype=torch.bool),
        ...     ("next", "terminated"): torch.zeros(batch, 1, dtype=torch.bool),
        ...     ("next", "reward"): torch.randn(batch, 1),
        ...     ("next", "observation"): torch.randn(batch, n_obs)}, [batch])
        >>> out = loss(data)
        >>> sorted(out.keys())  # doctest: +NORMALIZE_WHITESPACE
        ['alpha', 'base_level', 'entropy', 'loss_actor', 'loss_alpha', 'loss_qvalue',
         'num_points', 'xi']
        >>> (out["loss_actor"] + out["loss_qvalue"] + out["loss_alpha"]).backward()
    """

    def __init__(
        self,
        actor_network,
        qvalue_network,
        value_network=None,
        *,
        estimator: str | None = None,
        max_level: int = 10,
        base_level: int | None = None,
        scramble: str = "owen",
        level_decay: float = 1.0,
        sampler: SobolNormalSampler | None = None,
        actor_critic_call: str = "auto",
        **kwargs,
    ) -> None:
        if actor_critic_call not in ACTOR_CRITIC_CALLS:
            raise ValueError(
                f"actor_critic_call must be 'auto', 'vmap' or 'loop', got {actor_critic_call!r}."
            )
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
        super().__init__(actor_network, qvalue_network, value_network, **kwargs)
        self.sampler = sampler
        self._actor_critic_call = "loop" if self.deactivate_vmap else actor_critic_call

    #: largest ensemble for which ``actor_critic_call="auto"`` loops over critics on an accelerator
    auto_loop_max_critics = 4

    @property
    def actor_critic_call(self) -> str:
        """The resolved critic-call path of the actor term: ``"vmap"`` or ``"loop"``."""
        if self._actor_critic_call != "auto":
            return self._actor_critic_call
        on_cpu = self.log_alpha.device.type == "cpu"
        return "loop" if on_cpu or self.num_qvalue_nets <= self.auto_loop_max_critics else "vmap"

    def _make_vmap(self):
        super()._make_vmap()
        # one call per critic on the whole [n, N] batch (rebuilt with SACLoss's vmap functions)
        self._loop_qnetworkN0 = _vmap_func(
            self.qvalue_network, (None, 0), randomness=self.vmap_randomness, pseudo_vmap=True
        )

    @property
    def estimator(self) -> str:
        """The estimator kind of the actor term (the sampler's)."""
        return self.sampler.estimator

    @property
    def out_keys(self):
        if self._out_keys is None:
            keys = ["loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy"]
            if self._version == 1:
                keys.append("loss_value")
            self._out_keys = keys + ["num_points", "base_level", "xi"]
        return self._out_keys

    @out_keys.setter
    def out_keys(self, values):
        self._out_keys = values

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        td_out = super().forward(tensordict)
        sampler = self.sampler
        stats = {
            "num_points": float(sampler.last_num_evaluated),
            "base_level": float(sampler.base_level),
            "xi": float(sampler.last_xi or 0),
        }
        device = self.log_alpha.device
        if self.reduction != "none":
            for key, value in stats.items():
                td_out.set(key, torch.tensor(value, device=device))
        elif self.scalar_output_mode == "non_tensor":
            for key, value in stats.items():
                td_out.set_non_tensor(key, value)
        return td_out

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[Tensor, dict[str, Tensor]]:
        if self.sampler.estimator == "sac":
            self.sampler._record(None, 1, 1)
            return super().actor_loss(tensordict)
        weights = self._maybe_get_priority_weight(tensordict)
        with set_exploration_type(ExplorationType.RANDOM), self.actor_network_params.to_module(
            self.actor_network, preserve_module_state=False
        ):
            dist = self.actor_network.get_dist(tensordict)
        loc = _normal_parts(dist)[0]
        batch_ndim = tensordict.ndim
        noise, point_weight = self.sampler.sample(
            loc.shape[batch_ndim:].numel(), device=loc.device, dtype=loc.dtype
        )
        n = noise.shape[0]
        action, log_prob = reparameterize_at(dist, noise, batch_ndim)

        td_q = tensordict.select(*self.qvalue_network.in_keys, strict=False)
        td_q = td_q.expand(n, *tensordict.shape)
        td_q.set(self.tensor_keys.action, action)
        call = self._loop_qnetworkN0 if self.actor_critic_call == "loop" else self._vmap_qnetworkN0
        td_q = call(td_q, self._cached_detached_qvalue_params)
        min_q = td_q.get(self.tensor_keys.state_action_value).min(0)[0].squeeze(-1)
        if log_prob.shape != min_q.shape:
            raise RuntimeError(f"Losses shape mismatch: {log_prob.shape} and {min_q.shape}")
        w = point_weight.reshape(n, *([1] * batch_ndim))
        loss_actor = (w * (self._alpha * log_prob - min_q)).sum(0)
        weighted_log_prob = (w * log_prob.detach()).sum(0)
        loss_actor = self._reduce_loss(loss_actor, tensordict=tensordict, weights=weights)
        return loss_actor, {"log_prob": weighted_log_prob}
