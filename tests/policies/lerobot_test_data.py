"""Shared constants and stats of the LeRobot adapter tests (a unique name: not ``conftest``)."""

from __future__ import annotations

import torch

ACTION_DIM, STATE_DIM, CHUNK = 3, 4, 5
KINDS = ("pi0", "pi05", "smolvla")


def make_stats() -> dict[str, dict[str, torch.Tensor]]:
    """Non-trivial stats (every mode's keys), so a wrong inverse shows up in physical units."""
    s = STATE_DIM
    return {
        "observation.state": {
            "mean": torch.arange(s, dtype=torch.float32),
            "std": torch.full((s,), 2.0),
            "min": torch.full((s,), -5.0),
            "max": torch.full((s,), 5.0),
            "q01": torch.full((s,), -4.0),
            "q99": torch.full((s,), 4.0),
        },
        "action": {  # degrees-like arm joints and a 0..100 gripper
            "mean": torch.tensor([10.0, -20.0, 50.0]),
            "std": torch.tensor([5.0, 20.0, 30.0]),
            "min": torch.tensor([-45.0, -90.0, 0.0]),
            "max": torch.tensor([45.0, 90.0, 100.0]),
            "q01": torch.tensor([-40.0, -80.0, 2.0]),
            "q99": torch.tensor([35.0, 85.0, 98.0]),
        },
    }
