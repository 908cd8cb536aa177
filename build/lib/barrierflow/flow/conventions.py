"""Time-convention adapters: everything inside barrierflow uses τ = 0 noise → τ = 1 data.

LeRobot's π0, π0.5 and SmolVLA integrate ``t = 1 − τ`` from t = 1 (noise) to 0 with a
velocity ``u = noise − actions``; in our convention that velocity is ``v = −u``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import torch

Velocity = Callable[[torch.Tensor, torch.Tensor, Any], torch.Tensor]


def tau_to_lerobot_time(tau: torch.Tensor) -> torch.Tensor:
    """Our τ → LeRobot's t, computed in float64 and rounded once (as LeRobot rounds 1 − k/n)."""
    return (1.0 - tau.to(torch.float64)).to(tau.dtype)


def flip_time(lerobot_velocity: Velocity) -> Velocity:
    """Wrap ``u(x_t, t, condition)`` (t = 1 noise, u = noise − data) as canonical ``v(z, τ, c)``."""

    def velocity(z: torch.Tensor, tau: torch.Tensor, condition: Any) -> torch.Tensor:
        return -lerobot_velocity(z, tau_to_lerobot_time(tau), condition)

    velocity.__name__ = f"flip_time({getattr(lerobot_velocity, '__name__', 'velocity')})"
    return velocity
