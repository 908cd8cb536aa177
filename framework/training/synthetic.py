"""A scripted LeRobotDataset for tests and benchmarks: a 2-D point reaches a target (the
environment state); the image shows the target as one bright pixel."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from lerobot.utils.constants import OBS_ENV_STATE, OBS_STATE

from barrierflow.training.lerobot_data import hf_progress_bars_off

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


@hf_progress_bars_off()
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


def camera_features(image_size: int = 96) -> dict:
    """The SO-101 recipe's dataset features (6-D joint state and action, 17-D environment
    state, ``front`` and ``wrist`` RGB cameras stored as images)."""
    from barrierflow.sim.robots import get_robot

    names = list(get_robot("so101").names)
    image = {"dtype": "image", "shape": (image_size, image_size, 3), "names": ["height", "width", "channels"]}
    return {
        OBS_STATE: {"dtype": "float32", "shape": (6,), "names": names},
        "action": {"dtype": "float32", "shape": (6,), "names": names},
        OBS_ENV_STATE: {"dtype": "float32", "shape": (17,), "names": [f"env_{i}" for i in range(17)]},
        "observation.images.front": image,
        "observation.images.wrist": image,
    }


def _smooth_images(rng: np.random.Generator, frames: int, size: int, cells: int = 6) -> np.ndarray:
    """``(frames, size, size, 3)`` uint8: random colour fields on a ``cells``² grid, bilinearly
    upsampled and drifting between random key fields every 50 frames (compresses like a render,
    differs between frames and episodes)."""
    keys = rng.uniform(0, 255, (frames // 50 + 2, cells, cells, 3))
    t = np.arange(frames) / 50
    w = (t - np.floor(t))[:, None, None, None]
    coarse = (1 - w) * keys[t.astype(int)] + w * keys[t.astype(int) + 1]
    up = np.clip(np.linspace(-0.5, cells - 0.5, size), 0, cells - 1)  # pixel centres on the grid
    lo = np.minimum(up.astype(int), cells - 2)
    a = np.zeros((size, cells))
    a[np.arange(size), lo], a[np.arange(size), lo + 1] = 1 - (up - lo), up - lo
    return (a @ coarse.transpose(0, 3, 1, 2) @ a.T).transpose(0, 2, 3, 1).round().astype(np.uint8)


@hf_progress_bars_off()
def make_camera_dataset(
    root: Path, frames: int, episode_length: int = 200, seed: int = 0, image_size: int = 96, progress: bool = True
) -> Path:
    """Write a synthetic SO-101-shaped LeRobotDataset of ``frames`` frames under ``root`` with
    LeRobot's writer (images stored as PNG in the parquet files, as the recipe collects them):
    a random-walk joint state, its next value as the action, noisy object poses and smooth
    random camera images. Returns ``root``."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    if frames < 1:
        raise ValueError(f"frames={frames}: must be >= 1")
    if episode_length < 2:
        raise ValueError(f"episode_length={episode_length}: must be >= 2")
    rng = np.random.default_rng(seed)
    ds = LeRobotDataset.create(
        "synthetic/so101_cameras", 30, camera_features(image_size), root=root, robot_type="so101",
        use_videos=False, image_writer_threads=2,
    )
    full, rest = divmod(frames, episode_length)
    lengths = [episode_length] * full + ([rest] if rest else [])
    with tqdm(total=frames, desc=f"writing {frames} frames", unit="frame", disable=not progress) as bar:
        for n in lengths:
            q = np.cumsum(rng.normal(0, 0.5, (n + 1, 6)), axis=0).astype(np.float32)
            env = (rng.normal(0, 0.1, 17) + rng.normal(0, 0.001, (n, 17))).astype(np.float32)
            front, wrist = _smooth_images(rng, n, image_size), _smooth_images(rng, n, image_size)
            for t in range(n):
                ds.add_frame({
                    OBS_STATE: q[t], "action": q[t + 1], OBS_ENV_STATE: env[t], "task": "pick the cube",
                    "observation.images.front": front[t], "observation.images.wrist": wrist[t],
                })
            ds.save_episode()
            bar.update(n)
    ds.finalize()
    return Path(root)
