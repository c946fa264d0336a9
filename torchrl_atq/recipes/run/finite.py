"""Stop a run at its first non-finite update, naming the update, the term and what to change.

A learning rate too high for the problem makes the losses, then the weights, NaN or infinite; the
actions follow, and an environment fed NaN actions returns NaN rewards. Without a check the run trains
on and the first error names the environment. :class:`FiniteCheck` watches every update's outputs:
the loss terms (``loss_qvalue``, ``loss_actor``, ``loss_alpha`` or the algorithm's own ``loss_*``) and
the gradient norms where clipping computed them (``grad_norm_actor``, ``grad_norm_critic``). On the CPU
it checks each update as it ends. On another device a check after every update would wait for the
device each time, so it keeps a flag on the device (no host sync) and reads it every
:data:`DEVICE_CHECK_EVERY` updates, and at every :meth:`FiniteCheck.flush` (before each checkpoint and
evaluation: a checkpoint never holds non-finite weights). :func:`check_batch` checks each collected
batch's rewards and says whether the actions were already non-finite.

A stop raises :class:`NonFiniteError` (exit status :data:`EXIT_DIVERGED`, 65, EX_DATAERR); the run's
last checkpoint, written before the divergence, stays loadable.

Examples:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> check = FiniteCheck("cpu", last_checkpoint=lambda: "run/checkpoints/step_000000000100")
    >>> check(TensorDict({"loss_actor": torch.tensor(1.0), "loss_qvalue": torch.tensor(2.0)}))
    >>> check(TensorDict({"loss_actor": torch.tensor(1.0), "loss_qvalue": torch.tensor(float("nan"))}))
    Traceback (most recent call last):
    ...
    torchrl_atq.recipes.run.finite.NonFiniteError: Update 2 gave a non-finite loss_qvalue (nan): ...
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch

from torchrl_atq.recipes.run.resources import RunFault

__all__ = ["DEVICE_CHECK_EVERY", "EXIT_DIVERGED", "FiniteCheck", "NonFiniteError", "check_batch", "watched_keys"]

#: exit status of a run stopped at a non-finite loss, gradient norm, action or return (EX_DATAERR)
EXIT_DIVERGED = 65
#: on a non-CPU device, the updates between two reads of the device-side flag: one host sync per
#: 100 updates (at most 99 updates run past the first non-finite one; none is checkpointed)
DEVICE_CHECK_EVERY = 100
_FIXES = (
    "The usual fixes: a lower learning rate (optim.lr online, optim.actor_lr / optim.critic_lr offline, and "
    "optim.alpha_lr where set), gradient clipping (optim.max_grad_norm, e.g. 10), a smaller optim.utd_ratio (online)."
)


class NonFiniteError(RunFault):
    """A loss term, gradient norm, action or return became NaN or infinite; exit status :data:`EXIT_DIVERGED`."""

    kind = "diverged"
    exit_status = EXIT_DIVERGED


def watched_keys(out) -> list[str]:
    """The outputs of an update that must stay finite: every ``loss_*`` and ``grad_norm_*`` entry."""
    return [k for k in out.keys() if isinstance(k, str) and k.startswith(("loss_", "grad_norm_"))]


def _after(last_checkpoint: Callable[[], str | None] | None, fixes: bool = True) -> str:
    path = last_checkpoint() if last_checkpoint is not None else None
    if path is None:
        where = "No checkpoint was written before it."
    else:
        where = f"The last checkpoint, {path}, was written before it and loads."
    where += (
        " A resume keeps the run's settings (and would diverge again): start over with changed settings "
        "(restart=true, or another run dir)."
    )
    return f"{where} {_FIXES}" if fixes else where


class FiniteCheck:
    """Checks each update's loss terms and gradient norms for NaN / inf; raises :class:`NonFiniteError`.

    Args:
        device: where the updates run. On the CPU every call checks at once; elsewhere a device-side
            flag is updated (no host sync) and read every ``every`` calls and at :meth:`flush`.
        every (int, optional): the updates between two reads of the flag (default 1 on the CPU: each
            update checked at once; :data:`DEVICE_CHECK_EVERY` on another device).
        start (int): updates done before the first call (a resumed run's count): the message numbers
            updates from the run's start.
        last_checkpoint (callable, optional): returns the path of the run's last checkpoint (or ``None``),
            named in the message.
        keys (sequence of str, optional): the outputs to check (default :func:`watched_keys` of the first
            output seen).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> check = FiniteCheck("cpu", start=10)
        >>> check(TensorDict({"loss_actor": torch.tensor(1.0), "grad_norm_actor": torch.tensor(3.0)}))
        >>> check.updates
        11
        >>> check(TensorDict({"loss_actor": torch.tensor(1.0), "grad_norm_actor": torch.tensor(float("inf"))}))
        Traceback (most recent call last):
        ...
        torchrl_atq.recipes.run.finite.NonFiniteError: Update 12 gave a non-finite grad_norm_actor (inf): ...
    """

    def __init__(
        self,
        device="cpu",
        *,
        every: int | None = None,
        start: int = 0,
        last_checkpoint: Callable[[], str | None] | None = None,
        keys: Sequence[str] | None = None,
    ) -> None:
        self.device = torch.device(device)
        if every is None:
            every = 1 if self.device.type == "cpu" else DEVICE_CHECK_EVERY
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(f"FiniteCheck(every=...) must be an integer >= 1, got {every!r}.")
        self.every = every
        self.on_cpu = every == 1  # checked at once; otherwise the device-side flag (also on the CPU if asked)
        self.updates = int(start)
        self.last_checkpoint = last_checkpoint
        self.keys = None if keys is None else list(keys)
        self._first_bad: torch.Tensor | None = None  # per key: the first update it was non-finite, or -1
        self._pending = 0
        self._index: dict[tuple, torch.Tensor] = {}

    def __call__(self, out) -> None:
        """Check one update's output ``out`` (a TensorDict); counts the update."""
        self.updates += 1
        keys = self.keys if self.keys is not None else watched_keys(out)
        if self.keys is None:
            self.keys = keys
        found = [(k, out.get(k, None)) for k in keys]
        present = [k for k, v in found if v is not None]
        if not present:
            return
        values = [v.detach() for _, v in found if v is not None]
        if all(v.dim() == 0 for v in values):  # the usual scalars: one stack, one test
            finite = torch.isfinite(torch.stack(values))
        else:
            finite = torch.stack([torch.isfinite(v).all() for v in values])
        if self.on_cpu:
            if not bool(finite.all()):
                bad = ~finite
                shown = {
                    k: v.item() if v.numel() == 1 else "a tensor"
                    for k, v, b in zip(present, values, bad, strict=True)
                    if b
                }
                self._raise(shown, self.updates)
            return
        bad = ~finite
        index = self._index.get(tuple(present))
        if index is None:  # once per set of keys: a host-to-device copy would wait for the device
            index = self._index[tuple(present)] = torch.tensor([keys.index(k) for k in present], device=bad.device)
        if self._first_bad is None:
            self._first_bad = torch.full((len(keys),), -1, dtype=torch.long, device=bad.device)
        seen = self._first_bad[index]
        first = torch.where(bad & (seen < 0), torch.full_like(seen, self.updates), seen)  # no sync
        self._first_bad.index_copy_(0, index, first)
        self._pending += 1
        if self._pending >= self.every:
            self.flush()

    def flush(self) -> None:
        """Read the device-side flag (one host sync); raise :class:`NonFiniteError` for the first
        non-finite update since the last read. A no-op on the CPU (each update was checked)."""
        self._pending = 0
        if self._first_bad is None:
            return
        first = self._first_bad.tolist()
        bad = {k: u for k, u in zip(self.keys, first, strict=True) if u >= 0}
        if bad:
            update = min(bad.values())
            self._raise({k: float("nan") for k, u in bad.items() if u == update}, update, exact=False)

    def _raise(self, terms: dict[str, float], update: int, exact: bool = True) -> None:
        shown = ", ".join(f"{k} ({v})" if exact else k for k, v in terms.items())
        raise NonFiniteError(
            f"Update {update} gave a non-finite {shown}: the training diverged (its weights or optimizer "
            f"state are no longer finite), so the run stopped. {_after(self.last_checkpoint)}"
        )


def check_batch(batch, *, frames: int, last_checkpoint: Callable[[], str | None] | None = None) -> None:
    """Raise :class:`NonFiniteError` if a collected ``batch`` holds non-finite rewards, saying whether
    the policy's actions were already non-finite (a diverged actor, not the environment's fault).
    ``frames`` is the run's frame count after the batch. One host sync per batch."""
    reward = batch.get(("next", "reward"), None)
    action = batch.get("action", None)
    bad_reward = reward is not None and not bool(torch.isfinite(reward).all())
    bad_action = action is not None and not bool(torch.isfinite(action).all())
    if not (bad_reward or bad_action):
        return
    if bad_action:
        what = (
            "non-finite actions: the actor's outputs were NaN or infinite, so its weights diverged (the "
            "environment is not at fault" + ("; it returned non-finite rewards for them)" if bad_reward else ")")
        )
    else:
        what = (
            "non-finite rewards for finite actions: the environment produced NaN/inf rewards (check its "
            "reward and observation transforms)"
        )
    raise NonFiniteError(
        f"The batch collected up to frame {frames} holds {what}. The run stopped. "
        + _after(last_checkpoint, fixes=bad_action)
    )
