"""``policy: pi05``: LeRobot's π0.5, its config and registration."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from barrierflow.policies.lerobot.config import LeRobotConfig, lerobot_policy_type


@dataclass
class PI05Config(LeRobotConfig):
    """π0.5 fine-tuned through barrierflow (the fields of :class:`LeRobotConfig`)."""

    adapter: ClassVar[str] = "barrierflow.policies.pi05.modeling:PI05FlowPolicy"

    type: str = "pi05"


POLICY = lerobot_policy_type(PI05Config)
