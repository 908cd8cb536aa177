"""The sampler's callback API: a step context and four hooks."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import torch

from barrierflow.flow.action_space import ActionSpace
from barrierflow.flow.trace import SampleTrace

if TYPE_CHECKING:
    from barrierflow.kinematics import Kinematics


@dataclass
class StepContext:
    """Everything a callback may look at during one sampling run.

    ``z`` and ``v`` are in the policy's space, canonical convention (τ = 0 noise → 1 data);
    ``v`` already includes the corrections of earlier callbacks at this step, ``v_model``
    is the network's own. ``robot_state`` is the current physical joint state ``(B, dim)``
    when the caller provides it. ``scratch`` is per-run storage callbacks may use.
    """

    step: int
    num_steps: int
    tau: float
    dtau: float
    z: torch.Tensor
    v: torch.Tensor
    v_model: torch.Tensor
    condition: Any
    observation: Any
    action_space: ActionSpace
    kinematics: Kinematics | None
    robot_state: torch.Tensor | None
    trace: SampleTrace
    scratch: dict[str, Any] = field(default_factory=dict)
    z_next: torch.Tensor | None = None

    @property
    def batch_size(self) -> int:
        return self.z.shape[0]

    @property
    def tau_next(self) -> float:
        return self.tau + self.dtau

    @property
    def steps_left(self) -> int:
        """(1 − τ)/Δτ exactly: the Euler steps from this one to τ = 1, this one included."""
        return self.num_steps - self.step


class SamplerCallback:
    """Base class of sampler callbacks; override the hooks you need.

    Hooks, in order: ``on_sample_start`` (once, ``ctx.z`` is the noise, ``ctx.v`` is
    zeros), ``on_velocity`` (each step; return a correction δ shaped like ``ctx.v`` or
    None), ``on_step_end`` (each step, ``ctx.z_next`` set), ``on_sample_end`` (once,
    ``ctx.z`` is the final chunk). Callbacks run in list order; each sees the velocity
    corrected by the ones before it.
    """

    def on_sample_start(self, ctx: StepContext) -> None:
        """Called once before the first step."""

    def on_velocity(self, ctx: StepContext) -> torch.Tensor | None:
        """Return a velocity correction δ (policy space) or None for no change."""
        return None

    def on_step_end(self, ctx: StepContext) -> None:
        """Called after the Euler update ``z_next = z + (v + δ)Δτ``."""

    def on_sample_end(self, ctx: StepContext) -> None:
        """Called once with the final chunk in ``ctx.z``."""
