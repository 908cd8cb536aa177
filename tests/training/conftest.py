"""Shared fixtures: one scripted LeRobotDataset per session."""

from __future__ import annotations

import pytest

from barrierflow.training.synthetic import make_reach_dataset


@pytest.fixture(scope="session")
def reach_root(tmp_path_factory):
    """Root of a 12-episode scripted reach dataset (with a 12×12 image)."""
    root = tmp_path_factory.mktemp("reach") / "ds"
    make_reach_dataset(root, episodes=12, length=20)
    return root


@pytest.fixture(scope="session")
def camera_root(tmp_path_factory):
    """Root of a synthetic SO-101-shaped camera dataset: 230 frames in episodes of 50 (one
    parquet row group each) and a last one of 30, two 32×32 cameras."""
    from barrierflow.training.synthetic import make_camera_dataset

    return make_camera_dataset(
        tmp_path_factory.mktemp("cameras") / "ds", 230, episode_length=50, image_size=32, progress=False
    )
