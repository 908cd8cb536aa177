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
