"""Tiny offline LeRobot policies (random weights), built once per session."""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import pytest
import torch
from lerobot_test_data import ACTION_DIM, CHUNK, KINDS, STATE_DIM, make_stats

from barrierflow.policies.lerobot import from_lerobot, make_byte_tokenizer, make_tiny_policy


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
