"""LeRobot adapters (``policy: pi0 | pi05 | smolvla``): sampling, loading, fine-tuning."""

from barrierflow.policies.lerobot.adapter import (
    LeRobotFlowPolicy,
    PI0FlowPolicy,
    PI05FlowPolicy,
    PrefixCondition,
    SmolVLAFlowPolicy,
)
from barrierflow.policies.lerobot.factory import from_lerobot
from barrierflow.policies.lerobot.loading import (
    CheckpointMismatchError,
    check_state_dict,
    load_lerobot_policy,
    save_lerobot_policy,
)
from barrierflow.policies.lerobot.module import LeRobotPolicyModule, build_policy_module
from barrierflow.policies.lerobot.processors import action_space_of, make_processors
from barrierflow.policies.lerobot.tiny import TinySpec, make_tiny_policy, make_tiny_vlm
from barrierflow.policies.lerobot.tokenizer import make_byte_tokenizer

__all__ = [
    "CheckpointMismatchError",
    "LeRobotFlowPolicy",
    "LeRobotPolicyModule",
    "PI0FlowPolicy",
    "PI05FlowPolicy",
    "PrefixCondition",
    "SmolVLAFlowPolicy",
    "TinySpec",
    "action_space_of",
    "build_policy_module",
    "check_state_dict",
    "from_lerobot",
    "load_lerobot_policy",
    "make_byte_tokenizer",
    "make_processors",
    "make_tiny_policy",
    "make_tiny_vlm",
    "save_lerobot_policy",
]
