"""Plans for training: expert episodes of a LeRobotDataset, cut into sub-paths and resampled
to H waypoints (any piece of an expert path is an expert path between its own endpoints)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from lerobot.utils.constants import OBS_STATE
from torch.utils.data import Dataset

MIN_FRAMES = 40  # shortest sub-path (0.4 s of driving)


def load_episode_positions(root: str | Path, repo_id: str = "barrierflow/maze2d") -> list[np.ndarray]:
    """The (T, 2) positions ``observation.state[:, :2]`` of every episode, in order."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = Path(root)
    if not (root / "meta" / "info.json").is_file():
        raise ValueError(f"dataset {str(root)!r}: no LeRobotDataset here (make one with `barrierflow collect maze2d`)")
    hf = LeRobotDataset(repo_id, root=root).hf_dataset.with_format("numpy")
    states = np.asarray(hf[OBS_STATE], dtype=np.float64)
    episodes = np.asarray(hf["episode_index"])
    return [states[episodes == e, :2] for e in np.unique(episodes)]


def resample(path: np.ndarray, horizon: int) -> np.ndarray:
    """``path`` (T, n) linearly interpolated at ``horizon`` evenly spaced times."""
    t = np.linspace(0.0, len(path) - 1, horizon)
    return np.stack([np.interp(t, np.arange(len(path)), path[:, d]) for d in range(path.shape[1])], -1)


class PlanDataset(Dataset):
    """``length`` random plans: item i picks an episode and, with probability 1/2, the whole
    episode, else a random sub-path of ≥ ``MIN_FRAMES`` frames; resampled to ``horizon``.

    Items are ``{"plan": (H, 2) float32}`` in physical (D4RL world) coordinates. Item i is a
    pure function of (seed, i), so training is reproducible and resumable.
    """

    def __init__(self, episodes: list[np.ndarray], horizon: int, length: int = 100_000, seed: int = 0) -> None:
        if not episodes:
            raise ValueError("PlanDataset: no episodes")
        self.episodes = [e for e in episodes if len(e) >= MIN_FRAMES]
        if not self.episodes:
            raise ValueError(f"PlanDataset: every episode is shorter than {MIN_FRAMES} frames")
        self.horizon, self.length, self.seed = horizon, length, seed

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng((self.seed, i))
        ep = self.episodes[rng.integers(len(self.episodes))]
        if rng.random() < 0.5:
            piece = ep
        else:
            a = rng.integers(0, len(ep) - MIN_FRAMES + 1)
            b = rng.integers(a + MIN_FRAMES, len(ep) + 1)
            piece = ep[a:b]
        return {"plan": torch.as_tensor(resample(piece, self.horizon), dtype=torch.float32)}


def position_bounds(episodes: list[np.ndarray]) -> tuple[list[float], list[float]]:
    """Per-axis min and max of every position: the planner's MIN_MAX normalisation."""
    allpos = np.concatenate(episodes)
    return allpos.min(0).tolist(), allpos.max(0).tolist()
