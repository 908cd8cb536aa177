"""``policy: smolvla``: LeRobot's SmolVLA, its config and registration."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from barrierflow.policies.lerobot.config import LeRobotConfig, lerobot_policy_type


@dataclass
class SmolVLAConfig(LeRobotConfig):
    """SmolVLA fine-tuned through barrierflow (the fields of :class:`LeRobotConfig`; ``dtype`` unused)."""

    adapter: ClassVar[str] = "barrierflow.policies.smolvla.modeling:SmolVLAFlowPolicy"

    type: str = "smolvla"


POLICY = lerobot_policy_type(SmolVLAConfig)
