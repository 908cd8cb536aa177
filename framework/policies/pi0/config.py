"""``policy: pi0``: LeRobot's π0, its config and registration."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from barrierflow.policies.lerobot.config import LeRobotConfig, lerobot_policy_type


@dataclass
class PI0Config(LeRobotConfig):
    """π0 fine-tuned through barrierflow (the fields of :class:`LeRobotConfig`)."""

    adapter: ClassVar[str] = "barrierflow.policies.pi0.modeling:PI0FlowPolicy"

    type: str = "pi0"


POLICY = lerobot_policy_type(PI0Config)
