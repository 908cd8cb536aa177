"""A tiny offline π0 for the SO-101 (random weights, SO-101 units) saved as a LeRobot checkpoint.

Its action stats centre on ``TARGET``, a pose whose tool lies in ``ZONE``: unfiltered, the policy
drives the arm into the keep-out sphere; the rest pose is outside it.
"""

from __future__ import annotations

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import pytest
import torch
from lerobot_plugin_data import CAMERAS, CHUNK, REST, TARGET, ZONE, make_stats

from barrierflow.policies.lerobot import make_byte_tokenizer, make_processors, make_tiny_policy, save_lerobot_policy


@pytest.fixture()
def spy(monkeypatch):
    """Keep the policy lerobot-eval / lerobot-rollout loads, to read its safety report after the run."""
    from lerobot_policy_barrierflow.modeling_barrierflow_safe import BarrierflowSafePolicy

    loaded = []
    original = BarrierflowSafePolicy.from_pretrained.__func__

    def from_pretrained(cls, *args, **kwargs):
        loaded.append(original(cls, *args, **kwargs))
        return loaded[-1]

    monkeypatch.setattr(BarrierflowSafePolicy, "from_pretrained", classmethod(from_pretrained))
    return loaded


@pytest.fixture(scope="session")
def tokenizer():
    return make_byte_tokenizer()


def _save_tiny(kind, directory, tokenizer, **kwargs):
    keys = tuple(f"observation.images.{c}" for c in CAMERAS)
    policy = make_tiny_policy(kind, len(REST), len(REST), CHUNK, image_keys=keys, **kwargs)
    pre, post = make_processors(policy, make_stats(), tokenizer)
    save_lerobot_policy(policy, directory, pre, post, tokenizer)
    return directory


@pytest.fixture(scope="session")
def base_dir(tmp_path_factory, tokenizer):
    """A tiny π0 checkpoint directory (config, weights, processors, tokenizer)."""
    return _save_tiny("pi0", tmp_path_factory.mktemp("tiny_pi0"), tokenizer)


@pytest.fixture(scope="session")
def smolvla_dir(tmp_path_factory, tokenizer):
    """A tiny SmolVLA checkpoint directory (its tiny VLM copied inside)."""
    vlm = tmp_path_factory.mktemp("tiny_vlm")
    return _save_tiny("smolvla", tmp_path_factory.mktemp("tiny_smolvla"), tokenizer, vlm_dir=vlm)


@pytest.fixture(scope="session")
def safety():
    from lerobot_policy_barrierflow import SafetySection

    return SafetySection(barriers=[dict(ZONE)], e2e=True, inflate=0.01)


@pytest.fixture(scope="session")
def safe_dir(tmp_path_factory, base_dir, safety):
    """The tiny π0 wrapped with the safety section and saved as a barrierflow_safe checkpoint."""
    from lerobot_policy_barrierflow.modeling_barrierflow_safe import BarrierflowSafePolicy

    directory = tmp_path_factory.mktemp("safe_pi0")
    BarrierflowSafePolicy.wrap(base_dir, safety).save_pretrained(directory)
    return directory


@pytest.fixture()
def raw_observation():
    """One raw observation at the rest pose (LeRobot's layout after prepare_observation_for_inference)."""
    g = torch.Generator().manual_seed(3)
    obs = {"observation.state": torch.tensor([REST], dtype=torch.float32), "task": ["put the cube in the bowl"]}
    obs.update({f"observation.images.{c}": torch.rand(1, 3, 32, 32, generator=g) for c in CAMERAS})
    return obs


@pytest.fixture()
def target():
    return TARGET
