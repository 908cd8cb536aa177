"""Superellipse keep-out barrier ``h = Σ_d ((p_d − c_d)/r)^order − 1`` (the Maze2D peers' b₂)."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from barrierflow.plugins.barriers.base import Barrier, as_param, sum_last


class SuperellipseBarrier(Barrier):
    """Keep a frame outside the superellipse of even ``order`` and half-width ``radius``.

    ``order=2`` is a sphere scaled to ``h = ‖p − c‖²/r² − 1``; SafeDiffuser's Maze2D
    obstacle b₂ is ``order=4, radius=1``. An even order makes h convex, so its
    linearisation never over-estimates it. ∂h/∂p = order (p − c)^{order−1} / r^order.
    """

    def __init__(
        self, center: Sequence[float] | torch.Tensor, order: int = 4, radius: float = 1.0, frame: str | None = None
    ) -> None:
        super().__init__(frame)
        self.center = as_param(center, "center", "SuperellipseBarrier")
        if self.center.dim() == 0:
            raise ValueError(f"SuperellipseBarrier(center={self.center.tolist()}): expected a point")
        if isinstance(order, bool) or not isinstance(order, int) or order < 2 or order % 2:
            raise ValueError(f"SuperellipseBarrier(order={order!r}): expected an even integer >= 2")
        r = as_param(radius, "radius", "SuperellipseBarrier")
        if r.numel() != 1 or float(r) <= 0:
            raise ValueError(f"SuperellipseBarrier(radius={radius!r}): radius must be > 0")
        self.order = order
        self.radius = float(r)

    def h_task(self, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        d = self._scaled(p)
        d_last = d ** (self.order - 1)  # shared by h and its gradient
        return sum_last(d_last * d) - 1.0, d_last * (self.order / self.radius)

    def h_value(self, p: torch.Tensor) -> torch.Tensor:
        """h without its gradient (the same arithmetic as :meth:`h_task`: bit-identical values)."""
        d = self._scaled(p)
        return sum_last(d ** (self.order - 1) * d) - 1.0

    def _centred(self) -> tuple[torch.Tensor, float]:
        return self.center, 1.0

    def _centre_terms(self, diff: torch.Tensor, terms: torch.Tensor, grad: torch.Tensor | None) -> None:
        d = diff if self.radius == 1.0 else diff / self.radius
        d_last = d ** (self.order - 1)
        torch.mul(d_last, d, out=terms)
        if grad is not None:
            torch.mul(d_last, self.order / self.radius, out=grad)

    def distance(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """k(‖(p − c)/r‖_k − 1) = k((h + 1)^{1/k} − 1) for order k (h's units at the surface) and its slope:
        the gradient has norm between k^{1/2 + 1/k}/r and k/r everywhere but the centre, where
        ∇h = k((p − c)/r)^{k−1}/r vanishes."""
        s = (h + 1.0).clamp_min(0.0)
        root = s ** (1.0 / self.order)
        return self.order * (root - 1.0), root / s.clamp_min(1e-300)

    def _scaled(self, p: torch.Tensor) -> torch.Tensor:
        c = self._point(self.center, p)
        if c.shape[-1] != p.shape[-1]:
            raise ValueError(
                f"SuperellipseBarrier: center has {c.shape[-1]} components, the frame position has {p.shape[-1]}"
            )
        return p - c if self.radius == 1.0 else (p - c) / self.radius  # x / 1 is x: one operation fewer

    def __repr__(self) -> str:
        return (
            f"SuperellipseBarrier(center={self.center.tolist()}, order={self.order}, radius={self.radius}, "
            f"frame={self.frame!r})"
        )
