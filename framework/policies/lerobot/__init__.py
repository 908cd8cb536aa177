"""The base every LeRobot flow policy type shares (``policy: pi0 | pi05 | smolvla``, each in its
own folder): the adapter base, sampling, loading, fine-tuning, processors and tiny variants.

Attributes are imported on first use (see :mod:`barrierflow.policies`)."""

import importlib
from typing import Any

_WHERE = {
    "CheckpointMismatchError": "barrierflow.policies.lerobot.loading",
    "LeRobotConfig": "barrierflow.policies.lerobot.config",
    "LeRobotFlowPolicy": "barrierflow.policies.lerobot.adapter",
    "LeRobotPolicyModule": "barrierflow.policies.lerobot.module",
    "PrefixCondition": "barrierflow.policies.lerobot.adapter",
    "TinySpec": "barrierflow.policies.lerobot.tiny",
    "action_space_of": "barrierflow.policies.lerobot.processors",
    "adapter_class": "barrierflow.policies.lerobot.adapter",
    "build_policy_module": "barrierflow.policies.lerobot.module",
    "check_state_dict": "barrierflow.policies.lerobot.loading",
    "from_lerobot": "barrierflow.policies.lerobot.factory",
    "lerobot_types": "barrierflow.policies.lerobot.adapter",
    "load_lerobot_policy": "barrierflow.policies.lerobot.loading",
    "make_byte_tokenizer": "barrierflow.policies.lerobot.tokenizer",
    "make_processors": "barrierflow.policies.lerobot.processors",
    "make_tiny_policy": "barrierflow.policies.lerobot.tiny",
    "save_lerobot_policy": "barrierflow.policies.lerobot.loading",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
