"""Spherical keep-out barrier ``h = ‖p − c‖² − r²`` (``eq_spherical_barrier``)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from barrierflow.plugins.barriers.base import Barrier, as_param, sum_last


class SphereBarrier(Barrier):
    """Keep a frame outside the ball of ``radius`` around ``center``.

    ``center`` may be ``(d,)`` or per waypoint ``(H, d)`` (an obstacle moving over the
    chunk); ``radius`` must be > 0. ∂h/∂p = 2(p − c).
    """

    def __init__(
        self,
        center: Sequence[float] | torch.Tensor,
        radius: float,
        frame: str | None = None,
    ) -> None:
        super().__init__(frame)
        self.center = as_param(center, "center", "SphereBarrier")
        if self.center.dim() == 0:
            raise ValueError(f"SphereBarrier(center={self.center.tolist()}): expected a point")
        r = as_param(radius, "radius", "SphereBarrier")
        if r.numel() != 1 or float(r) <= 0:
            raise ValueError(f"SphereBarrier(radius={radius!r}): radius must be > 0")
        self.radius = float(r)
        if not (torch.isfinite(self.center.pow(2).sum()) and math.isfinite(self.radius**2)):
            raise ValueError(
                f"SphereBarrier(center=..., radius={radius!r}): too large, h = ‖p − c‖² − r² would overflow"
            )

    def h_task(self, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        diff = self._offset(p)
        return sum_last(diff * diff) - self.radius**2, 2.0 * diff

    def h_value(self, p: torch.Tensor) -> torch.Tensor:
        """``eq_spherical_barrier`` without its gradient."""
        diff = self._offset(p)
        return sum_last(diff * diff) - self.radius**2

    def _centred(self) -> tuple[torch.Tensor, float]:
        return self.center, self.radius**2

    def _centre_terms(self, diff: torch.Tensor, terms: torch.Tensor, grad: torch.Tensor | None) -> None:
        torch.mul(diff, diff, out=terms)
        if grad is not None:
            torch.mul(diff, 2.0, out=grad)

    def distance(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The signed distance in h's units at the surface, 2r(‖p − c‖ − r) = 2r(√(h + r²) − r), and its
        slope r/‖p − c‖: the gradient 2r(p − c)/‖p − c‖ has norm 2r where 2(p − c) vanishes, towards the
        centre (at the centre itself it is 0: singular)."""
        d = (h + self.radius**2).clamp_min(0.0).sqrt()
        return 2.0 * self.radius * (d - self.radius), self.radius / d.clamp_min(1e-12 * self.radius)

    def _offset(self, p: torch.Tensor) -> torch.Tensor:
        c = self._point(self.center, p)
        if c.shape[-1] != p.shape[-1]:
            raise ValueError(
                f"SphereBarrier: center has {c.shape[-1]} components, the frame position has {p.shape[-1]}"
            )
        return p - c

    def __repr__(self) -> str:
        return f"SphereBarrier(center={self.center.tolist()}, radius={self.radius}, frame={self.frame!r})"
