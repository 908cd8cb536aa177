"""LeRobot adapters (``policy: pi0 | pi05 | smolvla``): sampling, loading, fine-tuning.

Attributes are imported on first use (see :mod:`barrierflow.policies`)."""

import importlib
from typing import Any

_WHERE = {
    "CheckpointMismatchError": "barrierflow.policies.lerobot.loading",
    "LeRobotFlowPolicy": "barrierflow.policies.lerobot.adapter",
    "LeRobotPolicyModule": "barrierflow.policies.lerobot.module",
    "PI05FlowPolicy": "barrierflow.policies.lerobot.adapter",
    "PI0FlowPolicy": "barrierflow.policies.lerobot.adapter",
    "PrefixCondition": "barrierflow.policies.lerobot.adapter",
    "SmolVLAFlowPolicy": "barrierflow.policies.lerobot.adapter",
    "TinySpec": "barrierflow.policies.lerobot.tiny",
    "action_space_of": "barrierflow.policies.lerobot.processors",
    "build_policy_module": "barrierflow.policies.lerobot.module",
    "check_state_dict": "barrierflow.policies.lerobot.loading",
    "from_lerobot": "barrierflow.policies.lerobot.factory",
    "load_lerobot_policy": "barrierflow.policies.lerobot.loading",
    "make_byte_tokenizer": "barrierflow.policies.lerobot.tokenizer",
    "make_processors": "barrierflow.policies.lerobot.processors",
    "make_tiny_policy": "barrierflow.policies.lerobot.tiny",
    "make_tiny_vlm": "barrierflow.policies.lerobot.tiny",
    "save_lerobot_policy": "barrierflow.policies.lerobot.loading",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
