"""ONE gradient update for every script and benchmark: loss, backward, clipping, Adam, soft update.

The online and offline recipes, the dataset maker and the benchmarks all train through
:class:`SACUpdate`, so a training detail (zeroing, clipping, optimizer grouping, precision,
compile) is changed in one place. What it does per call:

1. ``loss(batch)`` (an :class:`~torchrl_atq.loss.ATQSACLoss`, or a TorchRL loss of the family:
   ``SACLoss``, ``CQLLoss``, ``IQLLoss``, ``BCLoss``), whose outputs named ``loss_*`` (or those of
   ``loss_keys``) are summed;
2. gradients zeroed (``set_to_none``), one backward of the summed losses;
3. optional gradient-norm clipping, the actor's and the critics' parameters clipped separately;
4. one Adam step over the parameter groups the loss has (actor, critics, state-value network,
   learned temperatures: ``log_alpha``, CQL's ``log_alpha_prime``) with their own learning rates:
   a single optimizer, measured faster than three (``benchmarks/update_cost.py``);
5. the soft (Polyak) update of the target networks, where the loss has any (TorchRL's
   :class:`~torchrl.objectives.SoftUpdate`; behaviour cloning has none).

Examples:
    >>> import torch
    >>> from torchrl.data import Bounded
    >>> from tensordict import TensorDict
    >>> from torchrl_atq.recipes.training.models import make_atq_loss, make_sac_models
    >>> spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
    >>> actor, qvalue = make_sac_models(3, spec, num_cells=16)
    >>> loss = make_atq_loss(actor, qvalue, estimator="qmc", max_level=3, base_level=2, seed=0)
    >>> update = SACUpdate(loss, lr=1e-3, max_grad_norm=10.0)
    >>> batch = TensorDict({"observation": torch.randn(8, 3), "action": spec.rand((8,)),
    ...     ("next", "observation"): torch.randn(8, 3), ("next", "reward"): torch.randn(8, 1),
    ...     ("next", "done"): torch.zeros(8, 1, dtype=torch.bool),
    ...     ("next", "terminated"): torch.zeros(8, 1, dtype=torch.bool)}, [8])
    >>> out = update(batch)
    >>> sorted(k for k in out.keys() if k.startswith("loss_"))
    ['loss_actor', 'loss_alpha', 'loss_qvalue']
    >>> update.num_updates, out["loss_actor"].requires_grad
    (1, False)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.objectives import SoftUpdate

__all__ = ["ADAM_IMPLEMENTATIONS", "COMPILE_SCOPES", "CudaGraphUpdate", "SACUpdate"]

#: accepted values of ``SACUpdate(adam=...)``: torch's fused CPU/CUDA kernel, the multi-tensor
#: (foreach) path, or the per-parameter loop
ADAM_IMPLEMENTATIONS = ("fused", "foreach", "for_loop")

#: accepted values of ``SACUpdate(compile_scope=...)``: the loss's forward (and its backward), or the whole step
COMPILE_SCOPES = ("loss", "update")


class SACUpdate:
    """One SAC / ATQ-SAC gradient update: forward, backward, clipping, Adam, soft target update.

    Args:
        loss: the loss module (``ATQSACLoss``, or TorchRL's ``SACLoss``, ``CQLLoss``, ``IQLLoss``,
            ``BCLoss``); its outputs named ``loss_*`` (or ``loss_keys``) are summed and
            differentiated once.

    Keyword Args:
        lr (float): learning rate of the actor and the critics (default 3e-4).
        actor_lr, critic_lr (float, optional): override ``lr`` for the actor / the critics
            (the offline recipe's SAC-N setting).
        alpha_lr (float, optional): learning rate of ``log_alpha`` (default: ``lr``).
        weight_decay (float): Adam weight decay of the actor and critics (never of log-alpha).
        adam_eps (float): Adam's epsilon (all groups).
        max_grad_norm (float, optional): clip the gradient norm of the actor's and of the
            critics' parameters, each group separately. ``None``: no clipping.
        target_update_polyak (float): ``eps`` of :class:`~torchrl.objectives.SoftUpdate`
            (target <- eps * target + (1 - eps) * online).
        adam (str): ``"fused"`` (default; torch's fused kernel, the fastest measured on the
            CPU), ``"foreach"`` or ``"for_loop"``. Same values up to rounding.
        compile (bool): ``torch.compile`` (default False; docs/performance.md says what it costs
            and saves). compile_mode (str, optional): its ``mode``.
        compile_scope (str): what ``compile=True`` compiles: ``"loss"`` (default) the loss module's
            forward, whose backward AOTAutograd compiles with it, while the backward call, clipping,
            Adam and the soft update stay eager; ``"update"`` the whole update step (graph breaks at
            the backward and the optimizer). On the CPU at 64x64 networks ``"loss"`` halved the
            SACLoss update after ~35-55 s of compiling and ``"update"`` ran slower than eager.
        compile_backend (str): the ``torch.compile`` backend (default ``"inductor"``; ``"eager"``
            captures the graph without generating code: what the tests use).
        loss_keys (sequence of str, optional): the outputs to sum (default: every ``loss_*``); e.g.
            CQL's without ``loss_actor_bc``, the behaviour-cloning warm-up term of CQLLoss.
        adam_betas (tuple of float): Adam's betas (default ``(0.9, 0.999)``; CrossQ: ``(0.5, 0.999)``).
        delayed_target_update (bool): soft-update the targets on the updates that train the actor
            only (TD3 and TD3+BC: every ``policy_delay``-th update); default False, every update.
        capturable (bool): build Adam ``capturable`` (its step counters on the device), which a
            CUDA-graph capture of ``step()`` needs (``compile.cudagraphs``; TorchRL's recipes pass
            ``capturable=device.type == "cuda"``). Default False: capturable Adam runs on CUDA only.
        policy_delay (int): update the actor and the temperature on every ``policy_delay``-th update
            only (CrossQ: 3; TD3: 2); the others are critic-only updates through the loss's
            ``critic_loss`` method (a loss without one refuses ``policy_delay > 1``). Adam skips the
            parameters without a gradient, so a critic-only update leaves the actor's and alpha's
            optimizer state as it is.

        critic_loss (str): the loss's method of a critic-only update, returning ``(loss, metadata)``
            (default ``"qvalue_loss"``: CrossQLoss, TD3BCLoss; TorchRL's TD3Loss calls it ``"value_loss"``).

    Attributes:
        optimizer (torch.optim.Adam): the single optimizer (groups ``actor``, ``critic``,
            ``value``, ``alpha``, in this order, those the loss has); checkpoint it with :meth:`state_dict`.
        target_updater (SoftUpdate or None): the target-network updater (None without targets).
        num_updates (int): updates done (checkpointed with :meth:`state_dict`: it sets the phase of
            ``policy_delay``).
    """

    def __init__(
        self,
        loss,
        *,
        lr: float = 3e-4,
        actor_lr: float | None = None,
        critic_lr: float | None = None,
        alpha_lr: float | None = None,
        weight_decay: float = 0.0,
        adam_eps: float = 1e-8,
        max_grad_norm: float | None = None,
        target_update_polyak: float = 0.995,
        adam: str = "fused",
        compile: bool = False,
        compile_mode: str | None = None,
        compile_scope: str = "loss",
        compile_backend: str = "inductor",
        loss_keys: Sequence[str] | None = None,
        adam_betas: Sequence[float] = (0.9, 0.999),
        policy_delay: int = 1,
        capturable: bool = False,
        delayed_target_update: bool = False,
        critic_loss: str = "qvalue_loss",
    ) -> None:
        if isinstance(policy_delay, bool) or not isinstance(policy_delay, int) or policy_delay < 1:
            raise ValueError(f"policy_delay must be an integer >= 1, got {policy_delay!r}.")
        if policy_delay > 1 and not callable(getattr(loss, critic_loss, None)):
            raise ValueError(
                f"policy_delay={policy_delay} needs critic-only updates, but {type(loss).__name__} has no "
                f"{critic_loss} method (CrossQLoss / ATQCrossQLoss / TD3BCLoss: qvalue_loss, TD3Loss: value_loss; "
                "critic_loss names it); use policy_delay=1."
            )
        betas = tuple(float(b) for b in adam_betas)
        if len(betas) != 2 or not all(0.0 <= b < 1.0 for b in betas):
            raise ValueError(f"adam_betas must be two numbers in [0, 1), got {adam_betas!r}.")
        if compile_scope not in COMPILE_SCOPES:
            raise ValueError(
                f"compile_scope must be one of {', '.join(map(repr, COMPILE_SCOPES))}, got {compile_scope!r}."
            )
        if adam not in ADAM_IMPLEMENTATIONS:
            raise ValueError(f"adam must be one of {', '.join(map(repr, ADAM_IMPLEMENTATIONS))}, got {adam!r}.")
        for name, value in (("lr", lr), ("actor_lr", actor_lr), ("critic_lr", critic_lr), ("alpha_lr", alpha_lr)):
            if value is not None and not value > 0:
                raise ValueError(f"{name} must be > 0, got {value!r}.")
        if max_grad_norm is not None and not max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be None or > 0, got {max_grad_norm!r}.")
        self.loss = loss
        self.loss_keys = None if loss_keys is None else tuple(loss_keys)
        self.max_grad_norm = max_grad_norm
        self.actor_params = list(loss.actor_network_params.values(True, True))
        critic = getattr(loss, "qvalue_network_params", None)
        self.critic_params = [] if critic is None else list(critic.values(True, True))
        value = getattr(loss, "value_network_params", None)  # SAC v1's and IQL's state-value network
        value_params = [] if value is None else list(value.values(True, True))
        # the temperatures that are learned (CQL's fixed_alpha keeps log_alpha as a buffer)
        alphas = [p for p in (getattr(loss, "log_alpha", None), getattr(loss, "log_alpha_prime", None)) if _learned(p)]
        candidates = [
            ("actor", self.actor_params, actor_lr or lr, weight_decay),
            ("critic", self.critic_params, critic_lr or lr, weight_decay),
            ("value", value_params, critic_lr or lr, weight_decay),
            ("alpha", alphas, alpha_lr or lr, 0.0),
        ]
        groups = [
            {"params": params, "lr": group_lr, "weight_decay": decay, "name": name}
            for name, params, group_lr, decay in candidates
            if params
        ]
        impl = {"fused": {"fused": True}, "foreach": {"foreach": True}, "for_loop": {"foreach": False}}[adam]
        self.optimizer = torch.optim.Adam(groups, eps=adam_eps, betas=betas, capturable=bool(capturable), **impl)
        self.policy_delay = policy_delay
        self.critic_loss = critic_loss
        self.delayed_target_update = bool(delayed_target_update)
        has_targets = any(name.startswith("target_") and name.endswith("_params") for name, _ in loss.named_children())
        self.target_updater = SoftUpdate(loss, eps=target_update_polyak) if has_targets else None
        self.num_updates = 0
        self.compile_scope = compile_scope if compile else None
        options = {"backend": compile_backend}
        if compile_backend == "inductor":
            options["mode"] = compile_mode
        if compile and isinstance(getattr(type(loss), "target_entropy", None), property):
            _ = loss.target_entropy  # SACLoss registers this buffer on first use: a compiled graph would not
        # the loss's forward: shapes static until one changes (ATQ's point count), then dynamic
        self._forward = torch.compile(loss, **options) if self.compile_scope == "loss" else loss
        self._step = self._eager_step
        if self.compile_scope == "update":
            self._step = torch.compile(self._eager_step, dynamic=True, **options)

    def _eager_step(self, batch: TensorDictBase) -> TensorDictBase:
        if self.num_updates % self.policy_delay == 0:  # every update, or every policy_delay-th one
            out = self._forward(batch)
            keys = self.loss_keys
            if keys is None:
                keys = [key for key in out.keys() if isinstance(key, str) and key.startswith("loss_")]
        else:  # a critic-only update (policy_delay > 1): the actor, its points and alpha are not touched
            loss_qvalue, _ = getattr(self.loss, self.critic_loss)(batch)
            out, keys = TensorDict({"loss_qvalue": loss_qvalue}), ["loss_qvalue"]
        total = sum(out.get(key) for key in keys if out.get(key, None) is not None)
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self.max_grad_norm is not None:  # the norms before clipping, kept for the loops' finite check
            out.set("grad_norm_actor", torch.nn.utils.clip_grad_norm_(self.actor_params, self.max_grad_norm))
            if self.critic_params:
                out.set("grad_norm_critic", torch.nn.utils.clip_grad_norm_(self.critic_params, self.max_grad_norm))
        self.optimizer.step()
        full_update = self.num_updates % self.policy_delay == 0
        if self.target_updater is not None and (full_update or not self.delayed_target_update):
            self.target_updater.step()
        return out.detach()

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        """Do one update on ``batch``; returns the loss outputs, detached."""
        out = self._step(batch)
        self.num_updates += 1
        return out

    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict(), "num_updates": self.num_updates}

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        self.num_updates = int(state.get("num_updates", 0))  # older checkpoints: no policy delay to phase


class CudaGraphUpdate:
    """A :class:`SACUpdate` whose step is captured once in a CUDA graph and replayed
    (:class:`tensordict.nn.CudaGraphModule`), with what the replay skips done around it.

    A replay runs the captured kernels only: none of the step's Python runs. So this wrapper
    advances ``num_updates`` itself, records the one-sample draw of ``estimator="sac"`` in the
    sampler's statistics, and for the one-level QMC / MC estimators draws each update's point set
    outside the graph into static tensors the captured actor term reads
    (:attr:`~torchrl_atq.actor_term.SharedPointActorTerm.external_points`): a fresh randomization
    every update, of one fixed shape. Where a graph cannot replay the update it refuses, before
    anything runs: a point count that changes with ``xi`` (the two-level estimators) and
    ``policy_delay > 1`` (two kinds of update). Without CUDA the graph module runs every call
    eagerly, so the result is the plain update's.

    Args:
        update (SACUpdate): the update to capture (build it ``capturable=True`` on CUDA).
        warmup (int): eager calls before the capture (default 5).

    Examples:
        >>> import warnings
        >>> import torch
        >>> from torchrl.data import Bounded
        >>> from torchrl_atq.recipes.training.models import make_atq_loss, make_sac_models
        >>> spec = Bounded(-torch.ones(2), torch.ones(2), (2,))
        >>> actor, qvalue = make_sac_models(3, spec, num_cells=8)
        >>> loss = make_atq_loss(actor, qvalue, estimator="qmc", max_level=3, base_level=2, seed=0)
        >>> with warnings.catch_warnings():
        ...     warnings.simplefilter("ignore")  # no CUDA here: the graph module says it runs eagerly
        ...     step = CudaGraphUpdate(SACUpdate(loss))
        >>> loss.external_points[0].shape  # 2^b points of the action's dimension, refilled per update
        torch.Size([4, 2])
    """

    def __init__(self, update: SACUpdate, *, warmup: int = 5) -> None:
        from tensordict.nn import CudaGraphModule

        from ...estimators import TWO_LEVEL_ESTIMATORS

        if update.policy_delay > 1:
            raise ValueError(
                f"A CUDA graph captures one update, but policy_delay={update.policy_delay} alternates "
                "critic-only and full updates; use policy_delay=1 or no CUDA graph."
            )
        loss = update.loss
        self.update = update
        self.sampler = getattr(loss, "sampler", None)
        estimator = None if self.sampler is None else self.sampler.estimator
        if estimator in TWO_LEVEL_ESTIMATORS:
            raise ValueError(
                f"A CUDA graph replays one set of tensor shapes, but estimator {estimator!r}'s point count "
                "changes with the stochastic level xi every update; use estimator 'sac', or 'qmc' / 'mc' "
                "with a fixed base level, or no CUDA graph."
            )
        self._fills_points = estimator not in (None, "sac")
        if self._fills_points:
            spec = loss.actor_network.spec
            action = spec[loss.tensor_keys.action] if hasattr(spec, "keys") else spec
            if len(action.shape) != 1:
                raise ValueError(f"A CUDA-graph update needs a flat action spec, got shape {tuple(action.shape)}.")
            param = next(iter(loss.actor_network_params.values(True, True)))
            self._draw_args = (int(action.shape[-1]), param.device, param.dtype)
            # sized from the settings (a one-level kind keeps its point count), without a draw
            num_points = self.sampler._kept_weights(None, param.device, param.dtype)[2].numel()
            loss.external_points = (
                torch.zeros(num_points, self._draw_args[0], device=param.device, dtype=param.dtype),
                torch.zeros(num_points, device=param.device, dtype=param.dtype),
            )
        self.graph = CudaGraphModule(update._step, in_keys=[], out_keys=[], warmup=warmup)

    def __call__(self, batch: TensorDictBase) -> TensorDictBase:
        """Do one update on ``batch`` (eagerly while warming up, then by replaying the graph)."""
        replay = self.graph.counter >= self.graph._warmup
        if self._fills_points:
            dim, device, dtype = self._draw_args
            noise, weight = self.sampler.sample(dim, device=device, dtype=dtype)
            static_noise, static_weight = self.update.loss.external_points
            static_noise.copy_(noise)
            static_weight.copy_(weight)
        out = self.graph(batch)
        if replay and self.sampler is not None and self.sampler.estimator == "sac":
            self.sampler.record_draw(None, 1, 1)  # what the captured actor term recorded in Python
        self.update.num_updates += 1
        return out

    def state_dict(self) -> dict:
        return self.update.state_dict()

    def load_state_dict(self, state: dict) -> None:
        self.update.load_state_dict(state)


def _learned(param) -> bool:
    """Whether ``param`` is a trained parameter (not ``None``, not a buffer)."""
    return isinstance(param, torch.nn.Parameter) and param.requires_grad
