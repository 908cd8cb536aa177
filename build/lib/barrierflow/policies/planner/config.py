"""``policy: planner``: the Maze2D flow-matching trajectory planner, its config and registration."""

from __future__ import annotations

from dataclasses import dataclass, field

from barrierflow.config.base import ConfigError
from barrierflow.config.policy import PolicyConfig, PolicyType


@dataclass
class PlannerConfig(PolicyConfig):
    """The temporal U-Net planner: ``chunk_size`` is H (the plan's waypoints, a multiple of the
    U-Net's stride), ``channels`` its widths per level and ``fold`` its time folding."""

    type: str = "planner"
    channels: list[int] = field(default_factory=lambda: [32, 64, 128])
    fold: int = 8

    def validate(self) -> None:
        """Raise a ConfigError naming the first invalid field."""
        super().validate()
        if not self.channels or min(self.channels) < 1:
            raise ConfigError(f"policy.channels={self.channels}: expected positive widths")
        if self.fold < 1:
            raise ConfigError(f"policy.fold={self.fold}: must be >= 1")


POLICY = PolicyType(
    name="planner",
    config=PlannerConfig,
    module=None,
    loader="barrierflow.policies.planner.module:load_flow_policy",
    fit="barrierflow.policies.planner.fit:fit_planner",
)
