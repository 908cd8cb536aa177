"""Resumable, rank-aware batch order: batch ``k`` is a pure function of (seed, k, rank); batches
fetched ahead by a background thread."""

from __future__ import annotations

import contextlib
import queue
import threading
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


def prefetched[T](batches: Iterator[T], depth: int = 2) -> Iterator[T]:
    """``batches`` in order, fetched up to ``depth`` ahead by a background thread.

    A streamed dataset's decoding (the image decoders release the GIL) then overlaps the training
    step, as DataLoader workers overlap it in LeRobot's training, without a worker process's copy of
    the dataset and its cache. The items must not draw from torch's global RNG: the order of the
    draws between the two threads would vary. An exception in the thread is raised here.
    """
    ready: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    end = object()

    def put(entry: tuple) -> bool:
        while not stop.is_set():
            with contextlib.suppress(queue.Full):
                ready.put(entry, timeout=0.1)
                return True
        return False

    def produce() -> None:
        try:
            for batch in batches:
                if not put((batch, None)):
                    return
            put((end, None))
        except BaseException as err:  # handed to the consumer
            put((end, err))

    thread = threading.Thread(target=produce, name="prefetch", daemon=True)
    thread.start()
    try:
        while True:
            batch, err = ready.get()
            if err is not None:
                raise err
            if batch is end:
                return
            yield batch
    finally:
        stop.set()  # the producer returns within its put timeout
        thread.join()
