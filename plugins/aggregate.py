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
    scaled = -kappa * h.flatten(1)
    h_chunk = -torch.logsumexp(scaled, dim=1) / kappa
    weights = torch.softmax(scaled, dim=1)  # exp(−κ(h_ij − h(z))), in one pass
    B, H, m = h.shape
    # Σ_j λ_ij ∇h_ij as one batched (1 × m)(m × n) product per waypoint: a broadcast product summed
    # over the barriers costs several times more on these small chunks.
    out = torch.bmm(weights.view(B * H, 1, m), grad.reshape(B * H, m, grad.shape[-1]))
    return h_chunk, out.view(B, H, -1)


def chunk_barrier_by_barrier(h: torch.Tensor, grad: torch.Tensor, kappa: float) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`chunk_barrier` for values (B, m, H) and gradients (B, m, H, n) stacked barrier after barrier
    (contiguous blocks: no per-waypoint interleaving copy); the same h(z) (B,) and ∂h/∂z (B, H, n)."""
    scaled = -kappa * h.flatten(1)
    weights = torch.softmax(scaled, dim=1).view(*h.shape, 1)
    return -torch.logsumexp(scaled, dim=1) / kappa, (weights * grad).sum(1)


def chunk_barrier_value(h: torch.Tensor, kappa: float) -> torch.Tensor:
    """``eq_log_exp`` alone, for (B, H, m) values (or any layout: every entry of a sample counts)."""
    return soft_min(h.flatten(1), kappa)


def soft_min(values: torch.Tensor, kappa: float) -> torch.Tensor:
    """``eq_log_exp`` over the last axis of ``values`` (…, N): several chunks' levels in one call; the sign folded
    into the division (the same values, one operation fewer)."""
    return torch.logsumexp(values * -kappa, dim=-1) / -kappa
