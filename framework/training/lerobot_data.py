"""LeRobotDataset loading for ``fit``: integrity checks, chunked features and an
episode-level val split."""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from lerobot.utils.constants import OBS_IMAGES

#: collection progress and the last episode commit, next to LeRobot's metadata
PROGRESS_FILE = "meta/barrierflow_collect.json"
#: the files that hold episodes (their sizes are recorded at every commit)
EPISODE_FILE_GLOBS = ("data/*/*.parquet", "meta/episodes/*/*.parquet", "videos/*/*/*.mp4")


class DatasetDamagedError(ValueError):
    """A local LeRobotDataset whose files are missing, truncated or inconsistent."""


@contextlib.contextmanager
def hf_progress_bars_off() -> Iterator[None]:
    """Hide Hugging Face datasets' own progress bars (``Map: …`` at every saved episode) while active; the
    previous setting is restored after. LeRobot's readers switch them back on when they finish, whatever they
    were before (``lerobot.utils.utils.SuppressProgressBars``), so that switch does nothing meanwhile."""
    import datasets.utils.logging as hf_logging
    from datasets.utils import are_progress_bars_disabled, disable_progress_bars, enable_progress_bars

    were_off = are_progress_bars_disabled()
    switch_on = hf_logging.enable_progress_bar
    disable_progress_bars()
    hf_logging.enable_progress_bar = lambda: None
    try:
        yield
    finally:
        hf_logging.enable_progress_bar = switch_on
        if not were_off:
            enable_progress_bars()


def read_json_file(path: Path, what: str) -> Any:
    """JSON from ``path``; a missing, truncated or invalid file raises a ValueError naming it."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ValueError(f"{what} {str(path)!r}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{what} {str(path)!r}: not valid JSON (truncated or corrupt?): {err}") from None


def episode_files(root: Path) -> dict[str, int]:
    """``{relative path: size}`` of every data, episode-metadata and video file under ``root``."""
    root = Path(root)
    return {
        str(p.relative_to(root)): p.stat().st_size for g in EPISODE_FILE_GLOBS for p in sorted(root.glob(g))
    }


def check_dataset(root: str | Path, flag: str = "train.dataset") -> None:
    """Raise :class:`DatasetDamagedError` naming the file when the dataset at ``root`` cannot be
    read offline: no or invalid ``meta/info.json``, unreadable parquet files, episode or frame
    counts that disagree with ``info.json``, or an episode written after the last commit of
    ``barrierflow collect`` (a collection killed while saving)."""
    import pyarrow.parquet as pq

    root = Path(root)
    where = f"{flag}={str(root)!r}"
    if not (root / "meta" / "info.json").is_file():
        raise DatasetDamagedError(
            f"{where}: not a LeRobotDataset (no meta/info.json); "
            "create one with `barrierflow collect RECIPE --out DIR`"
        )
    repair = "; `barrierflow collect RECIPE --out DIR --resume` repairs a collection that was killed"
    progress = root / PROGRESS_FILE
    if progress.is_file():
        commit = read_json_file(progress, f"{where}: collection progress").get("commit")
        if commit is not None and episode_files(root) != commit["files"]:
            raise DatasetDamagedError(
                f"{where}: files changed after the last committed episode "
                f"({commit['episodes']} episodes): an interrupted collection{repair}"
            )
    info = read_json_file(root / "meta" / "info.json", f"{where}: dataset info")
    rows = {"meta/episodes": 0, "data": 0}
    for kind in rows:
        for f in sorted((root / kind).glob("*/*.parquet")):
            try:
                rows[kind] += pq.read_metadata(f).num_rows
            except Exception as err:  # pyarrow raises several types for a bad footer
                rel = str(f.relative_to(root))
                raise DatasetDamagedError(f"{where}: {rel!r} is unreadable ({err}){repair}") from None
    expected = {"meta/episodes": info.get("total_episodes", 0), "data": info.get("total_frames", 0)}
    for kind, n in rows.items():
        if n != expected[kind]:
            what = "episodes" if kind == "meta/episodes" else "frames"
            raise DatasetDamagedError(
                f"{where}: meta/info.json lists {expected[kind]} {what} but {kind}/ holds {n}{repair}"
            )


def open_metadata(root: str | Path, repo_id: str | None = None) -> Any:
    """``LeRobotDatasetMetadata`` of a local dataset (offline; ``repo_id`` defaults to the
    directory name), after :func:`check_dataset` so a damaged dataset never sends LeRobot to
    the Hub."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    root = Path(root)
    check_dataset(root)
    return LeRobotDatasetMetadata(repo_id or f"local/{root.name}", root=root)


def split_episodes(n: int, val_fraction: float) -> tuple[list[int], list[int]]:
    """Last ``ceil``-ish ``val_fraction`` of the episodes for validation (at least one when
    ``val_fraction > 0`` and there are two or more episodes)."""
    n_val = round(n * val_fraction)
    if val_fraction > 0 and n > 1:
        n_val = max(1, n_val)
    n_val = min(n_val, n - 1)
    return list(range(n - n_val)), list(range(n - n_val, n))


def load_datasets(
    meta: Any, delta_indices: dict[str, list[int]], val_fraction: float
) -> tuple[Any, Any | None]:
    """``(train, val)`` LeRobotDatasets with ``delta_indices`` turned into timestamps."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    deltas = {k: [i / meta.fps for i in v] for k, v in delta_indices.items()} or None
    train_eps, val_eps = split_episodes(meta.total_episodes, val_fraction)

    def make(eps: list[int]) -> Any:
        return LeRobotDataset(meta.repo_id, root=meta.root, episodes=eps, delta_timestamps=deltas)

    return make(train_eps), (make(val_eps) if val_eps else None)


class CachedDataset:
    """Items of ``dataset`` decoded once and kept in memory (images as uint8), for small
    datasets on CPU where PNG decoding would dominate a step. A LeRobotDataset with image
    (not video) features is read column by column (:func:`lerobot_items`): LeRobot's own
    per-item path re-reads whole columns for every delta-indexed feature."""

    def __init__(self, dataset: Any) -> None:
        import torch

        items = lerobot_items(dataset)
        if items is None:
            items = []
            for i in range(len(dataset)):
                item = dict(dataset[i])
                for k, v in item.items():
                    if k.startswith(f"{OBS_IMAGES}.") and isinstance(v, torch.Tensor):
                        item[k] = (v * 255).round().to(torch.uint8)
                items.append(item)
        self.items = items
        self.meta = getattr(dataset, "meta", None)

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, i: int) -> dict[str, Any]:
        import torch

        item = dict(self.items[i])
        for k, v in item.items():
            if (
                isinstance(v, torch.Tensor)
                and v.dtype == torch.uint8
                and k.startswith(f"{OBS_IMAGES}.")
            ):
                item[k] = v.float() / 255
        return item


def lerobot_items(dataset: Any) -> list[dict[str, Any]] | None:
    """Every item of a LeRobotDataset as its ``__getitem__`` returns it (delta-indexed
    features clamped to the episode with ``<key>_is_pad``, the task string), images as
    uint8, built from whole columns; None when the dataset is not one this path covers
    (videos, image transforms, not a LeRobotDataset)."""
    import numpy as np
    import torch

    meta = getattr(dataset, "meta", None)
    hf = getattr(dataset, "hf_dataset", None)
    if meta is None or hf is None or meta.video_keys or getattr(dataset, "image_transforms", None):
        return None
    reader = getattr(dataset, "reader", None)
    deltas = dict(getattr(reader, "delta_indices", None) or {})
    n = len(hf)
    columns = hf[0:n]  # one batch through LeRobot's transform: lists of tensors per column
    absolute = torch.stack(columns["index"]).long().tolist()
    relative = {a: r for r, a in enumerate(absolute)}
    episodes = torch.stack(columns["episode_index"]).long().tolist()
    bounds = {
        e: (int(meta.episodes[e]["dataset_from_index"]), int(meta.episodes[e]["dataset_to_index"]))
        for e in set(episodes)
    }
    stacked = {}
    for k, col in columns.items():
        if k.startswith(f"{OBS_IMAGES}."):
            stacked[k] = torch.stack([(v * 255).round().to(torch.uint8) for v in col])
        elif isinstance(col[0], torch.Tensor):
            stacked[k] = torch.stack(col)
    tasks = [meta.tasks.iloc[int(t)].name for t in stacked["task_index"].tolist()]
    offsets = {k: np.asarray(v) for k, v in deltas.items()}
    items = []
    for r in range(n):
        start, end = bounds[episodes[r]]
        item: dict[str, Any] = {k: v[r] for k, v in stacked.items()}
        for k, off in offsets.items():
            want = absolute[r] + off
            rows = [relative[int(a)] for a in np.clip(want, start, end - 1)]
            item[k] = stacked[k][rows]
            item[f"{k}_is_pad"] = torch.as_tensor((want < start) | (want >= end))
        item["task"] = tasks[r]
        items.append(item)
    return items

