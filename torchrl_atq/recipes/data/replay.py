"""What an offline run samples from: a seeded subset of whole episodes, in a TorchRL replay buffer.

Examples:
    >>> import torch
    >>> from torchrl_atq.recipes.data.transitions import OfflineDataset, make_transitions
    >>> ep = torch.arange(10).repeat_interleave(3)  # 10 episodes of 3 steps
    >>> ds = OfflineDataset(make_transitions(torch.randn(30, 2), torch.rand(30, 1), torch.randn(30),
    ...     torch.randn(30, 2), torch.zeros(30), torch.zeros(30), ep), "hdf5", "toy")
    >>> rb = make_replay_buffer(select_fraction(ds, 0.5, seed=0), batch_size=4)
    >>> len(rb), rb.sample().batch_size
    (15, torch.Size([4]))
"""

from __future__ import annotations

import torch
from tensordict import TensorDict

from torchrl_atq.recipes.data.transitions import DatasetError, OfflineDataset

__all__ = ["make_replay_buffer", "select_fraction"]


def select_fraction(dataset: OfflineDataset, fraction: float, seed: int = 0) -> OfflineDataset:
    """Keep a random ``fraction`` of the episodes (whole episodes, chosen by ``seed``).

    ``round(fraction * E)`` episodes are drawn without replacement (at least one) with a
    ``torch.Generator`` seeded by ``seed``; their transitions are kept in dataset order. The
    metadata records the fraction, seed and episode counts.

    Examples:
        >>> from torchrl_atq.recipes.data.transitions import make_transitions
        >>> ep = torch.arange(10).repeat_interleave(3)  # 10 episodes of 3 steps
        >>> ds = OfflineDataset(make_transitions(torch.zeros(30, 1), torch.zeros(30, 1), torch.zeros(30),
        ...     torch.zeros(30, 1), torch.zeros(30), torch.zeros(30), ep), "hdf5", "toy")
        >>> sub = select_fraction(ds, 0.3, seed=1)
        >>> len(sub), sub.num_episodes, sub.metadata["fraction_episodes"]
        (9, 3, '3/10')
        >>> torch.equal(select_fraction(ds, 0.3, seed=1).data["episode"], sub.data["episode"])
        True
    """
    fraction = float(fraction)
    if not (0.0 < fraction <= 1.0):
        raise ValueError(f"dataset.fraction must be in (0, 1], got {fraction}.")
    if fraction == 1.0:
        return dataset
    episodes = torch.unique(dataset.data["episode"])
    total = episodes.numel()
    count = max(1, int(round(fraction * total)))
    generator = torch.Generator().manual_seed(int(seed))
    chosen = episodes[torch.randperm(total, generator=generator)[:count]]
    mask = torch.isin(dataset.data["episode"], chosen)
    metadata = dict(dataset.metadata, fraction=fraction, fraction_seed=int(seed), fraction_episodes=f"{count}/{total}")
    return OfflineDataset(dataset.data[mask], dataset.source, dataset.name, metadata)


def make_replay_buffer(
    dataset: OfflineDataset | TensorDict,
    batch_size: int,
    *,
    device: str | torch.device = "cpu",
    prefetch: int | None = None,
):
    """A :class:`~torchrl.data.TensorDictReplayBuffer` on a ``LazyTensorStorage`` holding every
    transition, sampled uniformly with replacement (``RandomSampler``, torch's global RNG)."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
    from torchrl.data.replay_buffers.samplers import RandomSampler

    data = dataset.data if isinstance(dataset, OfflineDataset) else dataset
    n = int(data.batch_size[0])
    if n == 0:
        raise DatasetError("Cannot build a replay buffer from an empty dataset.")
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(n, device=device),
        sampler=RandomSampler(),
        batch_size=int(batch_size),
        prefetch=prefetch,
    )
    rb.extend(data)
    return rb
