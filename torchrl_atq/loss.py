"""ATQSACLoss: TorchRL's SACLoss with a shared-point (ATQ / QMC / MC) policy-gradient estimator.

The actor term is :class:`~torchrl_atq.actor_term.SharedPointActorTerm`'s, shared with the rest of
the SAC family (:mod:`torchrl_atq.sac_family`); the reparameterization helpers are re-exported here.
"""

from __future__ import annotations

from tensordict import TensorDictBase
from torch import Tensor
from torchrl.objectives import SACLoss

from torchrl_atq.actor_term import (
    ACTOR_CRITIC_CALLS,
    ACTOR_CRITIC_DTYPES,
    AUTO_CHUNK_ROWS_CPU,
    AUTO_CHUNK_ROWS_CPU_LOW_PRECISION,
    SharedPointActorTerm,
    action_leaves,
    action_numel,
    check_actor_critic_dtype,
    reparameterize_at,
    reparameterize_leaves_at,
)

__all__ = [
    "ACTOR_CRITIC_CALLS",
    "ACTOR_CRITIC_DTYPES",
    "AUTO_CHUNK_ROWS_CPU",
    "AUTO_CHUNK_ROWS_CPU_LOW_PRECISION",
    "ATQSACLoss",
    "action_leaves",
    "action_numel",
    "check_actor_critic_dtype",
    "reparameterize_at",
    "reparameterize_leaves_at",
]


class ATQSACLoss(SharedPointActorTerm, SACLoss):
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
            CPU or number at most ``auto_loop_max_critics``, ``"vmap"`` otherwise, and inside
            ``torch.compile`` the loop, whose calls are then ``torch.func.functional_call`` per critic,
            which keeps the point count a dynamic size; ``deactivate_vmap=True`` always loops). Both
            give the same values; on a 2-core CPU the loop measured 1.4-2.9x faster at n >= 16 for 2
            and for 10 critics (``benchmarks/update_cost.py``, docs/results/update_cost.md). Either way the points
            are never looped over.
        actor_critic_dtype (torch.dtype or str, optional): precision of the critic evaluations on
            the ``[n, N]`` rows of the actor term. ``None`` (default): the critics' own dtype, exact.
            ``torch.bfloat16`` / ``torch.float16`` (or ``"bfloat16"`` / ``"float16"``): those
            evaluations run under :func:`torch.autocast` on the critics' device (AMX/AVX512-BF16
            CPUs, CUDA); the critic loss, the targets and the actor's distribution keep their
            dtype. How much error this adds against the estimator's own is measured in
            ``benchmarks/precision_accuracy.py`` (docs/results/update_cost.md). A dtype the device cannot
            autocast to raises a ValueError at the first forward.
        actor_chunk_rows (int, "auto" or None): evaluate the ``[n, N]`` rows in chunks of about
            this many rows (whole points, at least one per chunk). Each chunk's critic forward
            and its gradient with respect to the actions are computed at once and its
            activations freed, so the memory of the actor term does not grow with ``n`` (only
            ``min_q`` and ``dQ/da`` are kept, which is all the actor's gradient needs), and on a
            CPU the rows stay in cache. ``"auto"`` (default): on the CPU ``AUTO_CHUNK_ROWS_CPU``
            rows (8192) for exact evaluations and ``AUTO_CHUNK_ROWS_CPU_LOW_PRECISION`` (16384) under
            bf16/fp16 (measured), no chunking on other devices. ``None``: never chunk. When
            all rows fit in one chunk the critics are called once and differentiated by autograd
            as in SACLoss (bit-identical to the unchunked loss); chunked, values are the same and
            gradients agree to rounding.
        diagnostic_out_keys (bool): if ``True``, :attr:`out_keys` (and so the tuple of the
            tensordict-free call) end with :attr:`DIAGNOSTIC_KEYS`. Default ``False``: exactly
            SACLoss's out keys.
        **kwargs: every other keyword of :class:`~torchrl.objectives.SACLoss`
            (``num_qvalue_nets``, ``deactivate_vmap``, ``reduction``, ``alpha_init``, ...).

    Outputs: :attr:`out_keys` and the tuple returned by the tensordict-free call
    ``loss(observation=..., action=..., ...)`` are exactly SACLoss's (``loss_actor``,
    ``loss_qvalue``, ``loss_alpha``, ``alpha``, ``entropy``, and ``loss_value`` for SAC v1), for
    every estimator. The TensorDict returned by ``loss(td)`` also holds the diagnostics
    :attr:`DIAGNOSTIC_KEYS`: ``num_points`` (points evaluated for this actor term),
    ``base_level`` (the base level actually used: 0 for ``"stochastic_qmc"``) and ``xi`` (0 for
    one-level estimators); with ``reduction="none"`` they follow ``scalar_output_mode`` like
    ``alpha``. The sampler keeps them too (``loss.sampler.last_num_evaluated``,
    ``.effective_base_level``, ``.last_xi``). To get them from the tensordict-free call as well,
    pass ``diagnostic_out_keys=True`` (or set
    ``loss.out_keys = [*loss.out_keys, *ATQSACLoss.DIAGNOSTIC_KEYS]``).

    Composite actions: an actor whose distribution is a
    :class:`tensordict.nn.CompositeDistribution` with Normal / IndependentNormal / TanhNormal
    leaves works with every estimator: one point set of dimension the total number of action
    elements is shared by all leaves, split in sorted leaf-key order (:func:`action_leaves`), and
    the log-probabilities are summed over leaves as SACLoss does. Give ``action_spec`` (or
    ``target_entropy``) as for SACLoss.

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

    def actor_min_q(self, tensordict: TensorDictBase, actions: dict) -> Tensor:
        """``min_k Q_k(s_j, a_ij)`` on the ``[n, *batch]`` rows of the actor term: SAC's actor value,
        :meth:`~torchrl_atq.actor_term.SharedPointActorTerm.actor_value` (same arguments and return)."""
        return self.actor_value(tensordict, actions)
