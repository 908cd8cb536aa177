"""The kinematics interface barriers use: positions and Jacobians of named frames."""

from __future__ import annotations

from abc import ABC, abstractmethod

import torch


class Kinematics(ABC):
    """Maps physical joint arrays ``q`` of shape ``(..., n)`` to frame positions.

    ``n`` is the number of *action* dimensions the kinematics is defined on (it may include
    dimensions, such as a gripper, that move no frame: their Jacobian columns are zero).
    """

    #: number of action dimensions ``n`` expected in the last axis of ``q``
    dof: int
    #: names of the frames this kinematics can evaluate; the first is the default
    frames: tuple[str, ...]

    def resolve_frame(self, frame: str | None) -> str:
        """Return ``frame`` or the default frame, failing clearly on an unknown name."""
        if frame is None:
            return self.frames[0]
        if frame not in self.frames:
            raise ValueError(f"frame={frame!r}: unknown frame, expected one of {list(self.frames)}")
        return frame

    def check_q(self, q: torch.Tensor) -> None:
        """Validate the trailing dimension and finiteness of ``q``."""
        if q.shape[-1] != self.dof:
            raise ValueError(
                f"q: expected last dimension {self.dof} (the kinematics' dof), got shape {tuple(q.shape)}"
            )

    @abstractmethod
    def position(self, q: torch.Tensor, frame: str | None = None) -> torch.Tensor:
        """Frame position, shape ``(..., d)`` (``d`` = 3 for arms, 2 for planar point robots)."""

    @abstractmethod
    def position_and_jacobian(
        self, q: torch.Tensor, frame: str | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Position ``(..., d)`` and linear Jacobian ``∂p/∂q`` of shape ``(..., d, n)``."""
