"""Wall (half-space) barrier ``h = ⟨n, p⟩ − d`` (``eq_wall_barrier``)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from barrierflow.plugins.barriers.base import Barrier, as_param, per_waypoint


class WallBarrier(Barrier):
    """Keep a frame on the side of the plane ``⟨n, p⟩ = d`` that ``n`` points to.

    ``normal`` is normalised (a zero normal is rejected); ``offset`` is the plane's signed
    distance from the origin along the unit normal. Either may be given per waypoint,
    ``(H, d)`` / ``(H,)``, for a wall that moves over the chunk.
    """

    def __init__(
        self,
        normal: Sequence[float] | torch.Tensor,
        offset: float | Sequence[float] | torch.Tensor = 0.0,
        frame: str | None = None,
    ) -> None:
        super().__init__(frame)
        n = as_param(normal, "normal", "WallBarrier")
        if n.dim() == 0 or n.shape[-1] < 1:
            raise ValueError(f"WallBarrier(normal={n.tolist()}): expected a vector")
        norm = n.norm(dim=-1, keepdim=True)
        if (norm < 1e-12).any():
            raise ValueError(f"WallBarrier(normal={n.tolist()}): normal must be non-zero")
        self.normal = n / norm
        self.offset = as_param(offset, "offset", "WallBarrier")

    def h_task(self, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        n = self._normal(p)
        return (p * n).sum(-1) - per_waypoint(self.offset, p, 0), n.expand_as(p)

    def h_value(self, p: torch.Tensor) -> torch.Tensor:
        """``eq_wall_barrier`` without its (constant) gradient."""
        return (p * self._normal(p)).sum(-1) - per_waypoint(self.offset, p, 0)

    def _normal(self, p: torch.Tensor) -> torch.Tensor:
        n = per_waypoint(self.normal, p, 1)
        if n.shape[-1] != p.shape[-1]:
            raise ValueError(f"WallBarrier: normal has {n.shape[-1]} components, the frame position has {p.shape[-1]}")
        return n

    def __repr__(self) -> str:
        return f"WallBarrier(normal={self.normal.tolist()}, offset={self.offset.tolist()}, frame={self.frame!r})"
