"""A LeRobotDataset read on demand, so ``fit``'s memory does not grow with the frames.

Numeric columns (state, actions, indices: a few dozen bytes a frame) are read once with
pyarrow; images stay in the parquet files and are decoded per item from the row group that
holds them, every camera of a row group in one read (a miss reads the whole row group: the
read, not the decoding, dominates a miss). The encoded images of recently used row groups are
kept in an LRU cache bounded by ``cache_mb``, and decoded frames (uint8, as the in-memory cache keeps
them) up to ``decoded_mb``: the first frames read are kept, since training samples every frame alike
(an eviction would not raise the hit rate), so a dataset whose images fit trains at the in-memory
rate after its first epoch, and a larger one still has flat memory. Both are per DataLoader worker.
Items are what ``LeRobotDataset[i]`` returns (delta-indexed features clamped to the episode,
``<key>_is_pad``, the task string), images as float CHW in [0, 1].
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
import torch

_INDEX_COLUMNS = ("index", "episode_index", "frame_index", "timestamp", "task_index")


class StreamedDataset(torch.utils.data.Dataset):
    """Frames of ``episodes`` of the local dataset ``meta`` (a ``LeRobotDatasetMetadata``),
    with ``delta_indices`` (``{feature: [frame offsets]}``) as LeRobot applies them."""

    def __init__(
        self, meta: Any, episodes: list[int], delta_indices: dict[str, list[int]] | None, cache_mb: float = 256,
        decoded_mb: float = 0,
    ) -> None:
        import pyarrow.parquet as pq

        if meta.video_keys:
            raise ValueError(f"StreamedDataset: video features {meta.video_keys} are not supported; use train.cache")
        for name, value in (("cache_mb", cache_mb), ("decoded_mb", decoded_mb)):
            if not value >= 0:  # NaN too
                raise ValueError(f"{name}={value}: must be >= 0")
        self.meta, self.root = meta, Path(meta.root)
        self.deltas = {k: np.asarray(v, dtype=np.int64) for k, v in (delta_indices or {}).items()}
        self.image_keys = list(meta.image_keys)
        self.numeric_keys = [
            k for k, f in meta.features.items()
            if f["dtype"] not in ("image", "video", "string") and k not in _INDEX_COLUMNS
        ]
        self.cache_bytes = int(cache_mb * 2**20)
        self.decoded_bytes = int(decoded_mb * 2**20)
        wanted = set(episodes)
        numeric: dict[str, list[np.ndarray]] = {k: [] for k in (*_INDEX_COLUMNS, *self.numeric_keys)}
        self._where: list[tuple[int, int, int]] = []  # row -> (file, row group, offset in it)
        self.files = sorted(self.root.glob("data/*/*.parquet"))
        for fi, path in enumerate(self.files):
            pf = pq.ParquetFile(path)
            for rg in range(pf.num_row_groups):
                table = pf.read_row_group(rg, columns=list(numeric))
                ep = table.column("episode_index").to_numpy()
                keep = np.flatnonzero(np.isin(ep, list(wanted)))
                for k in numeric:
                    numeric[k].append(_column_array(table.column(k))[keep])
                self._where += [(fi, rg, int(i)) for i in keep]
        self.columns = {k: np.concatenate(v) if v else np.zeros(0) for k, v in numeric.items()}
        index = self.columns["index"].astype(np.int64)
        self._row_of = np.full(int(index.max()) + 1 if index.size else 0, -1, dtype=np.int64)  # absolute -> row
        self._row_of[index] = np.arange(index.size)
        self._bounds = {
            int(e): (int(meta.episodes[int(e)]["dataset_from_index"]), int(meta.episodes[int(e)]["dataset_to_index"]))
            for e in np.unique(self.columns["episode_index"])
        }
        self._tasks = {int(i): name for name, i in zip(meta.tasks.index, meta.tasks["task_index"], strict=True)}
        self._cache: OrderedDict[tuple[int, int], dict[str, Any]] = OrderedDict()
        self._cached = 0
        self._decoded: dict[int, dict[str, torch.Tensor]] = {}  # row -> {camera: uint8 CHW}
        self._decoded_held = 0
        self._files: dict[int, Any] = {}

    def __len__(self) -> int:
        return len(self._where)

    def __getitem__(self, r: int) -> dict[str, Any]:
        c = self.columns
        absolute, episode = int(c["index"][r]), int(c["episode_index"][r])
        item: dict[str, Any] = {k: torch.as_tensor(c[k][r]) for k in (*_INDEX_COLUMNS, *self.numeric_keys)}
        item["timestamp"] = item["timestamp"].float()
        start, end = self._bounds[episode]
        for key, offsets in self.deltas.items():
            want = absolute + offsets
            item[key] = torch.as_tensor(c[key][self._row_of[np.clip(want, start, end - 1)]])
            item[f"{key}_is_pad"] = torch.as_tensor((want < start) | (want >= end))
        if self.image_keys:
            for key, image in self._frame_images(r).items():
                item[key] = image.float().div_(255)
        item["task"] = self._tasks[int(c["task_index"][r])]
        return item

    def _frame_images(self, r: int) -> dict[str, torch.Tensor]:
        """Row ``r``'s images as uint8 CHW, decoded once while ``decoded_mb`` has room for them."""
        images = self._decoded.get(r)
        if images is None:
            fi, rg, offset = self._where[r]
            images = {key: _decode(encoded[offset].as_py()) for key, encoded in self._row_group_images(fi, rg).items()}
            size = sum(im.nbytes for im in images.values())
            if self._decoded_held + size <= self.decoded_bytes:
                self._decoded[r] = images
                self._decoded_held += size
        return images

    def _row_group_images(self, fi: int, rg: int) -> dict[str, Any]:
        """``{camera: pyarrow binary array}`` of the encoded images in row group ``rg`` of file
        ``fi``, every camera in one read (an item needs them all), LRU-cached."""
        import pyarrow.parquet as pq

        slot = (fi, rg)
        if slot in self._cache:
            self._cache.move_to_end(slot)
            return self._cache[slot]
        if fi not in self._files:
            self._files[fi] = pq.ParquetFile(self.files[fi])
        table = self._files[fi].read_row_group(rg, columns=self.image_keys)
        images = {k: table.column(k).combine_chunks().field("bytes") for k in self.image_keys}
        size = _nbytes(images)
        if size <= self.cache_bytes:
            self._cache[slot] = images
            self._cached += size
            while self._cached > self.cache_bytes:
                _, old = self._cache.popitem(last=False)
                self._cached -= _nbytes(old)
        return images

    def __getstate__(self) -> dict[str, Any]:
        """DataLoader workers start with empty caches and their own file handles."""
        state = dict(self.__dict__)
        state["_cache"], state["_cached"], state["_files"] = OrderedDict(), 0, {}
        state["_decoded"], state["_decoded_held"] = {}, 0
        return state


def _nbytes(images: dict[str, Any]) -> int:
    """Bytes held by one cache slot (the arrays' buffers: encoded images and their offsets)."""
    return sum(a.nbytes for a in images.values())


def _decode(encoded: bytes) -> torch.Tensor:
    """An encoded (PNG) image as uint8 CHW RGB; lossless, so PIL's pixels."""
    from torchvision.io import ImageReadMode, decode_image

    data = torch.frombuffer(bytearray(encoded), dtype=torch.uint8)
    return decode_image(data, mode=ImageReadMode.RGB)


def _column_array(column: Any) -> np.ndarray:
    """A pyarrow column as a numpy array of its own dtype (list columns as ``(rows, n)``)."""
    import pyarrow as pa

    arr = column.combine_chunks()
    if pa.types.is_list(arr.type) or pa.types.is_fixed_size_list(arr.type) or pa.types.is_large_list(arr.type):
        return arr.flatten().to_numpy(zero_copy_only=False).reshape(len(arr), -1)
    return arr.to_numpy(zero_copy_only=False)


def streamed_datasets(
    meta: Any, delta_indices: dict[str, list[int]], val_fraction: float, cache_mb: float = 256, decoded_mb: float = 0
) -> tuple[StreamedDataset, StreamedDataset | None]:
    """``(train, val)`` with the episode split of :func:`~barrierflow.training.lerobot_data.load_datasets`; the
    validation set reads a few batches, so it keeps no decoded frames."""
    from barrierflow.training.lerobot_data import split_episodes

    train_eps, val_eps = split_episodes(meta.total_episodes, val_fraction)
    train = StreamedDataset(meta, train_eps, delta_indices, cache_mb, decoded_mb)
    return train, (StreamedDataset(meta, val_eps, delta_indices, cache_mb) if val_eps else None)
