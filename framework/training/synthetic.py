"""A scripted LeRobotDataset for tests and benchmarks: a 2-D point reaches a target (the
environment state); the image shows the target as one bright pixel."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE

FPS = 10
IMG = 12


def features(with_images: bool = True) -> dict:
    """LeRobot feature spec of the scripted reach dataset."""
    f = {
        OBS_STATE: {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
        OBS_ENV_STATE: {"dtype": "float32", "shape": (2,), "names": ["tx", "ty"]},
        "action": {"dtype": "float32", "shape": (2,), "names": ["x", "y"]},
    }
    if with_images:
        f["observation.images.front"] = {
            "dtype": "image",
            "shape": (IMG, IMG, 3),
            "names": ["height", "width", "channels"],
        }
    return f


def expert_step(pos: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The scripted expert: move at most 0.15 towards the target."""
    d = target - pos
    n = float(np.linalg.norm(d))
    return target.copy() if n < 0.15 else pos + d / n * 0.15


def make_reach_dataset(
    root: Path, episodes: int = 8, length: int = 20, seed: int = 0, with_images: bool = True
):
    """Write the dataset under ``root`` and return it loaded back with LeRobot's API."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    rng = np.random.default_rng(seed)
    ds = LeRobotDataset.create(
        "test/reach", FPS, features(with_images), root=root, use_videos=False
    )
    for _ in range(episodes):
        pos = rng.uniform(-1, 1, 2).astype(np.float32)
        target = rng.uniform(-1, 1, 2).astype(np.float32)
        for _ in range(length):
            nxt = expert_step(pos, target).astype(np.float32)
            frame = {
                OBS_STATE: pos.copy(),
                OBS_ENV_STATE: target.copy(),
                "action": nxt,
                "task": "reach the target",
            }
            if with_images:
                img = np.zeros((IMG, IMG, 3), dtype=np.uint8)
                ij = np.clip(((target + 1) / 2 * (IMG - 1)).round().astype(int), 0, IMG - 1)
                img[ij[1], ij[0]] = 255
                frame["observation.images.front"] = img
            ds.add_frame(frame)
            pos = nxt
        ds.save_episode()
    ds.finalize()
    return LeRobotDataset("test/reach", root=root)
