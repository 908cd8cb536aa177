"""LeRobotDataset loading for ``fit``: chunked features and an episode-level val split."""

from __future__ import annotations

from pathlib import Path
from typing import Any


def open_metadata(root: str | Path, repo_id: str | None = None) -> Any:
    """``LeRobotDatasetMetadata`` of a local dataset (offline; ``repo_id`` defaults to the
    directory name)."""
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata

    root = Path(root)
    if not (root / "meta" / "info.json").is_file():
        raise ValueError(
            f"train.dataset={str(root)!r}: not a LeRobotDataset (no meta/info.json); "
            "create one with `barrierflow collect RECIPE --out DIR`"
        )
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
    datasets on CPU where PNG decoding would dominate a step."""

    def __init__(self, dataset: Any) -> None:
        import torch

        self.items = []
        for i in range(len(dataset)):
            item = dict(dataset[i])
            for k, v in item.items():
                if k.startswith("observation.images.") and isinstance(v, torch.Tensor):
                    item[k] = (v * 255).round().to(torch.uint8)
            self.items.append(item)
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
                and k.startswith("observation.images.")
            ):
                item[k] = v.float() / 255
        return item


def lerobot_builder() -> Any:
    """``build_policy_module`` of the LeRobot adapters (ImportError when unavailable)."""
    try:
        from barrierflow.policies.lerobot import build_policy_module
    except ImportError:
        from barrierflow.policies.lerobot.module import build_policy_module
    return build_policy_module
