"""Synthetic flows with known targets, for the demo, the benchmarks and tests: the sampler and
the safety filters run on them exactly as on a trained policy."""

from __future__ import annotations

from typing import Any

import torch


def concentrated_velocity(z: torch.Tensor, tau: torch.Tensor, condition: Any) -> torch.Tensor:
    """Concentrated flow v = (x₁ − z)/(1 − τ) towards the target chunk ``condition`` (H, n) or (B, H, n)."""
    x1 = condition.to(z.dtype)
    return (x1 - z) / (1.0 - tau).clamp_min(1e-3).view(-1, 1, 1)


def line_chunk(start: tuple[float, float], end: tuple[float, float], horizon: int) -> torch.Tensor:
    """A straight-line target chunk (H, 2) from ``start`` to ``end``."""
    s = torch.linspace(0.0, 1.0, horizon, dtype=torch.float64).unsqueeze(1)
    return torch.tensor(start, dtype=torch.float64) * (1 - s) + torch.tensor(end, dtype=torch.float64) * s
