"""Inpainting: pin chosen waypoints of every iterate to given values (a planner's start and goal)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from barrierflow.flow.callbacks import SamplerCallback, StepContext


class Inpaint(SamplerCallback):
    """Make ``z_{k+1}[:, indices] = values`` after every step (Diffuser's ``apply_conditioning``).

    ``values`` (B, len(indices), policy_dim) are read from ``ctx.condition[key]``. Put this
    callback last: it overrides whatever the callbacks before it did to those waypoints (a copy
    first as well lets safety callbacks see the pinned waypoints in the step they correct).
    """

    def __init__(self, indices: Sequence[int], key: str = "pinned") -> None:
        if not indices:
            raise ValueError("Inpaint(indices=[]): pin at least one waypoint")
        self.indices = list(indices)
        self.key = key

    def _values(self, ctx: StepContext) -> torch.Tensor:
        try:
            values = ctx.condition[self.key]
        except (KeyError, TypeError) as err:
            raise ValueError(f"Inpaint: the condition must be a mapping with {self.key!r} values") from err
        expected = (ctx.batch_size, len(self.indices), ctx.z.shape[-1])
        if tuple(values.shape) != expected:
            raise ValueError(f"Inpaint: condition[{self.key!r}] has shape {tuple(values.shape)}, expected {expected}")
        return values.to(ctx.z)

    def on_velocity(self, ctx: StepContext) -> torch.Tensor | None:
        delta = torch.zeros_like(ctx.v)
        target = self._values(ctx)
        delta[:, self.indices] = (target - ctx.z[:, self.indices]) / ctx.dtau - ctx.v[:, self.indices]
        return delta
