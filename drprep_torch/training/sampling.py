"""Batches of index tensors for :class:`~drprep_torch.training.dataset.DRPointDataset`'s fast path.

``DataLoader(ds, batch_size=None, sampler=DRPointBatchSampler(ds, 4096))`` hands each index
batch to ``ds[indices]``, which gathers the whole batch at once. The sampler reads the
Dataset's length at every epoch, so a reselection that changes the number of samples is
picked up at the next epoch; across processes it shards like ``DistributedSampler`` (every
rank the same number of batches, the shards disjoint and together covering the set).

:class:`BatchLoader` (``batch_loader(ds, 4096, num_workers=2)``) is that DataLoader with one
more step: with workers, each gathers several batches per hand-over to the main process,
which splits them again.
"""

from __future__ import annotations

from collections.abc import Iterator

import torch
import torch.distributed as dist


class DRPointBatchSampler(torch.utils.data.Sampler):
    """Yields ``(B,) int64`` index tensors over ``range(len(dataset))``.

    Args:
        dataset: anything with ``__len__`` (read anew every epoch).
        batch_size: samples per batch.
        shuffle: a new permutation every epoch (seeded by ``seed + epoch``, the same on every
            rank).
        drop_last: drop the last, incomplete batch of each rank.
        seed: base seed of the permutations.
        num_replicas, rank: sharding across processes; default to the initialised process
            group's world size and rank, else one replica.
    """

    def __init__(
        self,
        dataset,
        batch_size: int,
        shuffle: bool = True,
        drop_last: bool = False,
        seed: int = 0,
        num_replicas: int | None = None,
        rank: int | None = None,
    ) -> None:
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if num_replicas is None:
            num_replicas = (
                dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1
            )
        if rank is None:
            rank = dist.get_rank() if dist.is_available() and dist.is_initialized() else 0
        if not 0 <= rank < num_replicas:
            raise ValueError(f"rank {rank} is not in [0, {num_replicas})")
        self.dataset = dataset
        self.batch_size = batch_size
        self.shuffle = shuffle
        self.drop_last = drop_last
        self.seed = seed
        self.num_replicas = num_replicas
        self.rank = rank
        self.epoch = 0

    def set_epoch(self, epoch: int) -> None:
        """Choose the epoch whose permutation the next iteration uses."""
        self.epoch = epoch

    def _shard(self) -> torch.Tensor:
        n = len(self.dataset)
        if self.shuffle:
            generator = torch.Generator().manual_seed(self.seed + self.epoch)
            order = torch.randperm(n, generator=generator)
        else:
            order = torch.arange(n)
        if n and n % self.num_replicas:
            # Pad by repeating the start so every rank gets the same number of samples.
            padding = self.num_replicas - n % self.num_replicas
            order = torch.cat([order, order.repeat(-(-padding // n))[:padding]])
        return order[self.rank :: self.num_replicas]

    def __iter__(self) -> Iterator[torch.Tensor]:
        shard = self._shard()
        self.epoch += 1
        stop = len(shard) - len(shard) % self.batch_size if self.drop_last else len(shard)
        for start in range(0, stop, self.batch_size):
            yield shard[start : start + self.batch_size]

    @property
    def num_samples(self) -> int:
        """Samples each rank gets this epoch (the set padded to a multiple of the ranks)."""
        return -(-len(self.dataset) // self.num_replicas)

    def __len__(self) -> int:
        n = self.num_samples
        return n // self.batch_size if self.drop_last else -(-n // self.batch_size)


class BatchLoader:
    """Iterates ``(B, ...)`` batch dicts of a Dataset whose ``ds[indices]`` gathers a batch.

    A :class:`torch.utils.data.DataLoader` (``batch_size=None``) with a
    :class:`DRPointBatchSampler` underneath; with workers each worker gathers
    ``batches_per_fetch`` batches (default 16) at once and they are split here: handing a tensor
    from a worker to the main process costs about the same for 4096 samples as for 32768 (the
    shared-memory hand-over, not the gather, limits small batches). The batches and their order
    are those of the sampler with ``batch_size``.

    Attributes:
        loader: the underlying DataLoader. sampler: its :class:`DRPointBatchSampler`.
    """

    def __init__(
        self,
        dataset,
        batch_size: int = 4096,
        shuffle: bool = True,
        drop_last: bool = False,
        seed: int = 0,
        num_replicas: int | None = None,
        rank: int | None = None,
        batches_per_fetch: int | None = None,
        **loader_kwargs,
    ) -> None:
        workers = loader_kwargs.get("num_workers", 0)
        if batches_per_fetch is None:
            batches_per_fetch = 16 if workers else 1
        if batches_per_fetch < 1:
            raise ValueError(f"batches_per_fetch must be >= 1, got {batches_per_fetch}")
        self.batch_size = batch_size
        self.drop_last = drop_last
        self.batches_per_fetch = batches_per_fetch
        self.sampler = DRPointBatchSampler(
            dataset, batch_size * batches_per_fetch, shuffle, False, seed, num_replicas, rank
        )
        self.loader = torch.utils.data.DataLoader(
            dataset, batch_size=None, sampler=self.sampler, **loader_kwargs
        )

    def set_epoch(self, epoch: int) -> None:
        self.sampler.set_epoch(epoch)

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        b = self.batch_size
        for fetched in self.loader:
            n = len(next(iter(fetched.values())))
            for start in range(0, n, b):
                if self.drop_last and start + b > n:
                    break
                yield {name: value[start : start + b] for name, value in fetched.items()}

    def __len__(self) -> int:
        n = self.sampler.num_samples
        return n // self.batch_size if self.drop_last else -(-n // self.batch_size)


def batch_loader(dataset, batch_size: int = 4096, **kwargs) -> BatchLoader:
    """A :class:`BatchLoader`: batched gathers, no per-sample collation (``kwargs``: ``shuffle``,
    ``drop_last``, ``seed``, ``num_replicas``, ``rank``, ``batches_per_fetch`` and any
    DataLoader argument such as ``num_workers``, ``persistent_workers``, ``pin_memory``)."""
    return BatchLoader(dataset, batch_size, **kwargs)
