"""``policy: pi0 | pi05 | smolvla``: LeRobot's flow-matching VLAs, their config and registrations."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from barrierflow.config.policy import PolicyConfig, PolicyType


@dataclass
class LeRobotConfig(PolicyConfig):
    """A LeRobot policy fine-tuned through barrierflow's Trainer: ``pretrained_path`` (local
    directory or hub id; the hub needs network), ``tokenizer_path`` (local tokenizer directory
    for offline use), ``max_action_dim`` / ``max_state_dim`` (padding),
    ``freeze_vision_encoder``, ``train_expert_only``, ``dtype`` and ``overrides`` (extra
    fields passed to the LeRobot config as-is; ``tiny: true`` builds a tiny random-weight
    variant, see :mod:`barrierflow.policies.lerobot.module`)."""

    type: Literal["pi0", "pi05", "smolvla"] = "pi0"
    pretrained_path: str | None = None
    tokenizer_path: str | None = None
    max_action_dim: int | None = None
    max_state_dim: int | None = None
    freeze_vision_encoder: bool = True
    train_expert_only: bool = False
    dtype: Literal["float32", "bfloat16"] = "float32"
    overrides: dict[str, Any] = field(default_factory=dict)


def _lerobot_type(name: str) -> PolicyType:
    return PolicyType(
        name=name,
        config=LeRobotConfig,
        module="barrierflow.policies.lerobot.module:build_policy_module",
        loader="barrierflow.policies.lerobot.factory:load_flow_policy",
    )


PI0, PI05, SMOLVLA = _lerobot_type("pi0"), _lerobot_type("pi05"), _lerobot_type("smolvla")
