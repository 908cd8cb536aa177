"""Resumable, rank-aware batch order: batch ``k`` is a pure function of (seed, k, rank)."""

from __future__ import annotations

from collections.abc import Iterator

import torch
from torch.utils.data import Sampler


class ResumableBatchSampler(Sampler[list[int]]):
    """Infinite shuffled batches over ``n`` items, starting at global batch ``start``.

    Epoch ``e`` is a permutation drawn from ``seed`` and ``e``; each global batch of
    ``batch_size * world`` indices is split into ``world`` contiguous rank slices, so a
    single process with ``batch_size * world`` sees exactly the union of the ranks' data.
    """

    def __init__(
        self, n: int, batch_size: int, seed: int = 0, rank: int = 0, world: int = 1, start: int = 0
    ) -> None:
        if n < batch_size * world:
            raise ValueError(
                f"dataset of {n} samples is smaller than one global batch "
                f"(batch_size {batch_size} x {world} devices); lower train.batch_size"
            )
        self.n, self.batch_size, self.seed = n, batch_size, seed
        self.rank, self.world, self.start = rank, world, start
        self.per_epoch = n // (batch_size * world)

    def __iter__(self) -> Iterator[list[int]]:
        k = self.start
        while True:
            epoch, offset = divmod(k, self.per_epoch)
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
            perm = torch.randperm(self.n, generator=g)
            gb = self.batch_size * self.world
            for b in range(offset, self.per_epoch):
                chunk = perm[b * gb : (b + 1) * gb]
                lo = self.rank * self.batch_size
                yield chunk[lo : lo + self.batch_size].tolist()
                k += 1

    def __len__(self) -> int:
        return self.per_epoch
