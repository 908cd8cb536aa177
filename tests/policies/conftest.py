"""Tiny offline LeRobot policies (random weights), built once per session."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest
import torch
from barrierflow.policies.lerobot import from_lerobot, make_byte_tokenizer, make_tiny_policy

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


@pytest.fixture(scope="session")
def tokenizer():
    return make_byte_tokenizer()


@pytest.fixture(scope="session")
def vlm_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("tiny_smolvlm")


@pytest.fixture(scope="session")
def tiny_policies(vlm_dir):
    """One tiny policy of each kind (seeded, so reproducible)."""
    return {k: make_tiny_policy(k, ACTION_DIM, STATE_DIM, CHUNK, vlm_dir=vlm_dir) for k in KINDS}


@pytest.fixture(scope="session")
def adapters(tiny_policies, tokenizer):
    return {k: from_lerobot(p, make_stats(), tokenizer=tokenizer) for k, p in tiny_policies.items()}


@pytest.fixture()
def observation():
    """A raw (unnormalised, untokenised) batch of two observations."""
    g = torch.Generator().manual_seed(1)
    return {
        "observation.state": torch.randn(2, STATE_DIM, generator=g) * 3,
        "observation.images.cam": torch.rand(2, 3, 32, 32, generator=g),
        "task": ["pick up the red cube", "place it in the bin"],
    }
