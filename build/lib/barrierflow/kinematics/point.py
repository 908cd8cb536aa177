"""Identity kinematics: a point (or planar) robot whose action is its position."""

from __future__ import annotations

import torch

from barrierflow.kinematics.base import Kinematics


class PointKinematics(Kinematics):
    """``p(q) = q`` for a ``dim``-dimensional point robot (Maze2D, point masses).

    The Jacobian is the identity. The single frame is called ``"point"``.
    """

    def __init__(self, dim: int = 2) -> None:
        if not isinstance(dim, int) or dim < 1:
            raise ValueError(f"PointKinematics(dim={dim!r}): dim must be a positive integer")
        self.dof = dim
        self.frames = ("point",)

    def position(self, q: torch.Tensor, frame: str | None = None) -> torch.Tensor:
        self.resolve_frame(frame)
        self.check_q(q)
        return q

    def position_and_jacobian(
        self, q: torch.Tensor, frame: str | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        self.resolve_frame(frame)
        self.check_q(q)
        eye = torch.eye(self.dof, dtype=q.dtype, device=q.device)
        return q, eye.expand(*q.shape[:-1], self.dof, self.dof)

    def __repr__(self) -> str:
        return f"PointKinematics(dim={self.dof})"
