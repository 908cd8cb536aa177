"""The chunk barrier: a κ-smoothed soft-min over waypoints and barriers (``eq_log_exp``)."""

from __future__ import annotations

import torch


def chunk_barrier(h: torch.Tensor, grad: torch.Tensor, kappa: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Aggregate per-waypoint barriers into one chunk barrier and its gradient.

    ``h``: (B, H, m) values of m barriers at H waypoints; ``grad``: (B, H, m, n) their
    ∇_q. Returns ``h(z) = −(1/κ) ln Σ exp(−κ h_ij)`` (``eq_log_exp``) of shape (B,) and
    ``∂h/∂z`` (B, H, n) with weights ``λ_ij = exp(−κ (h_ij − h(z)))`` (``eq_log_exp_deriv``).
    Theorem 1: ``min h − ln(Hm)/κ ≤ h(z) ≤ min h``.
    """
    if kappa <= 0:
        raise ValueError(f"kappa={kappa!r}: must be > 0")
    flat = h.flatten(1)
    h_chunk = -torch.logsumexp(-kappa * flat, dim=1) / kappa
    weights = torch.exp(-kappa * (h - h_chunk.view(-1, *([1] * (h.dim() - 1)))))
    return h_chunk, (weights.unsqueeze(-1) * grad).sum(dim=2)


def chunk_barrier_value(h: torch.Tensor, kappa: float) -> torch.Tensor:
    """``eq_log_exp`` alone, for (B, H, m) values."""
    return -torch.logsumexp(-kappa * h.flatten(1), dim=1) / kappa
