"""The config every LeRobot flow policy type shares, and how such a type registers.

Each type (``pi0``, ``pi05``, ``smolvla`` or a third-party one) is its own folder whose
``config.py`` subclasses :class:`LeRobotConfig` and registers it with :func:`lerobot_policy_type`;
its ``modeling.py`` holds the adapter that ``adapter`` names.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

from barrierflow.config.policy import PolicyConfig, PolicyType


@dataclass
class LeRobotConfig(PolicyConfig):
    """A LeRobot policy fine-tuned through barrierflow's Trainer: ``pretrained_path`` (local
    directory or hub id; the hub needs network), ``tokenizer_path`` (local tokenizer directory
    for offline use), ``max_action_dim`` / ``max_state_dim`` (padding),
    ``freeze_vision_encoder``, ``train_expert_only``, ``dtype`` (π0 / π0.5) and ``overrides``
    (extra fields passed to the LeRobot config as-is; ``tiny: true`` builds a tiny random-weight
    variant, see :mod:`barrierflow.policies.lerobot.module`).

    A subclass sets ``type`` to LeRobot's own name of the policy type and ``adapter`` to its
    :class:`~barrierflow.policies.lerobot.adapter.LeRobotFlowPolicy` subclass
    (``"module:Class"``, imported when first used, so reading a recipe imports no model)."""

    adapter: ClassVar[str]

    pretrained_path: str | None = None
    tokenizer_path: str | None = None
    max_action_dim: int | None = None
    max_state_dim: int | None = None
    freeze_vision_encoder: bool = True
    train_expert_only: bool = False
    dtype: Literal["float32", "bfloat16"] = "float32"
    overrides: dict[str, Any] = field(default_factory=dict)


def lerobot_policy_type(config: type[LeRobotConfig]) -> PolicyType:
    """The registration of a LeRobot flow policy type: named by ``config.type``, trained and
    loaded by the builders every LeRobot type shares."""
    return PolicyType(
        name=config.type,
        config=config,
        module="barrierflow.policies.lerobot.module:build_policy_module",
        loader="barrierflow.policies.lerobot.factory:load_flow_policy",
    )
