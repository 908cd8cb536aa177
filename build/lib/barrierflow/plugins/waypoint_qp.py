"""Exact per-waypoint QPs with a few half-space rows (SafeDiffuser's and SafeFlowMatcher's QP).

Each waypoint solves ``min ‖u − u_ref‖² + Σ_j p_j s_j²  s.t.  a_jᵀu + s_j ≥ c_j, s_j ≥ 0``
(``p_j = inf``: a hard row, no slack). Its dual is the small LCP ``μ ≥ 0, Kμ − g ≥ 0,
μᵀ(Kμ − g) = 0`` with ``K = AAᵀ + diag(1/p)``, ``g = c − A u_ref``; with m ≤ 4 rows every
active set is tried, so the answer is exact (no iterations, no tolerance to tune) and the
primal is ``u = u_ref + Aᵀμ``, ``s = μ/p``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import torch

MAX_ROWS = 4
FEASIBLE_TOL = 1e-9


@dataclass
class WaypointQPResult:
    """``u`` (N, n) the solutions, ``mu`` (N, m) the multipliers, ``slack`` (N, m) the
    relaxation of each row (zero on hard rows), ``infeasible`` (N,) rows that no active set
    satisfies (parallel, contradicting hard rows): those keep the least-squares solution."""

    u: torch.Tensor
    mu: torch.Tensor
    slack: torch.Tensor
    infeasible: torch.Tensor


def solve_waypoint_qp(
    u_ref: torch.Tensor, A: torch.Tensor, c: torch.Tensor, penalty: torch.Tensor | float = float("inf")
) -> WaypointQPResult:
    """Solve N independent QPs: ``u_ref`` (N, n), rows ``A`` (N, m, n) ≥ ``c`` (N, m).

    ``penalty`` (scalar or (N, m)): slack weight p of each row; ``inf`` for a hard row.
    """
    if u_ref.dim() != 2 or A.dim() != 3 or c.dim() != 2:
        raise ValueError(f"solve_waypoint_qp: expected u_ref (N, n), A (N, m, n), c (N, m); got "
                         f"{tuple(u_ref.shape)}, {tuple(A.shape)}, {tuple(c.shape)}")
    N, m, n = A.shape
    if u_ref.shape != (N, n) or c.shape != (N, m):
        raise ValueError(f"solve_waypoint_qp: shapes disagree: u_ref {tuple(u_ref.shape)}, A {tuple(A.shape)}, "
                         f"c {tuple(c.shape)}")
    if not 1 <= m <= MAX_ROWS:
        raise ValueError(f"solve_waypoint_qp: {m} rows per waypoint; expected 1..{MAX_ROWS}")
    p = torch.as_tensor(penalty, dtype=A.dtype, device=A.device).expand(N, m)
    if (p <= 0).any() or torch.isnan(p).any():
        raise ValueError("solve_waypoint_qp(penalty=...): slack weights must be > 0 (inf for hard rows)")
    # tiny per-waypoint matrices: elementwise products beat batched matmuls by far on a CPU
    K = (A.unsqueeze(2) * A.unsqueeze(1)).sum(-1) + torch.diag_embed(1.0 / p)
    g = c - (A * u_ref.unsqueeze(1)).sum(-1)
    best_mu = torch.zeros_like(g)
    best_cost = torch.full((N,), float("inf"), dtype=A.dtype, device=A.device)
    found = torch.zeros(N, dtype=torch.bool, device=A.device)
    tol = FEASIBLE_TOL * (1 + g.abs().amax(1, keepdim=True))
    for size in range(m + 1):
        for active in itertools.combinations(range(m), size):
            mu = torch.zeros_like(g)
            if active:
                mu[:, list(active)] = _solve_active(K, g, list(active))
            Kmu = (K * mu.unsqueeze(1)).sum(-1)
            residual = Kmu - g
            ok = (mu >= -tol).all(1) & (residual >= -tol).all(1)
            cost = 0.5 * (mu * Kmu).sum(-1)  # = primal cost at the optimum
            better = ok & (~found | (cost < best_cost))
            best_mu = torch.where(better.unsqueeze(1), mu.clamp_min(0), best_mu)
            best_cost = torch.where(better, cost, best_cost)
            found |= ok
    infeasible = ~found
    if infeasible.any():
        fallback = (torch.linalg.pinv(K[infeasible]) @ g[infeasible].unsqueeze(-1)).squeeze(-1).clamp_min(0)
        best_mu[infeasible] = fallback
    u = u_ref + (A * best_mu.unsqueeze(-1)).sum(1)
    slack = torch.where(torch.isinf(p), torch.zeros_like(best_mu), best_mu / p)
    return WaypointQPResult(u, best_mu, slack, infeasible)


def _solve_active(K: torch.Tensor, g: torch.Tensor, idx: list[int]) -> torch.Tensor:
    """μ_S = K_SS⁻¹ g_S: explicit for one and two rows (the common case), pinv otherwise;
    singular blocks (zero or parallel rows) get the pseudo-inverse's minimum-norm answer."""
    if len(idx) == 1:
        k = K[:, idx[0], idx[0]]
        return torch.where(k > 0, g[:, idx[0]] / torch.where(k > 0, k, 1.0), 0.0).unsqueeze(1)
    if len(idx) == 2:
        i, j = idx
        a, b, d = K[:, i, i], K[:, i, j], K[:, j, j]
        det = a * d - b * b
        good = det > 1e-12 * (a * d).clamp_min(1e-300)
        safe = torch.where(good, det, 1.0)
        mu = torch.stack([(d * g[:, i] - b * g[:, j]) / safe, (a * g[:, j] - b * g[:, i]) / safe], 1)
        if not bool(good.all()):
            bad = ~good
            sub = K[bad][:, idx][:, :, idx]
            mu[bad] = (torch.linalg.pinv(sub) @ g[bad][:, idx].unsqueeze(-1)).squeeze(-1)
        return mu
    return (torch.linalg.pinv(K[:, idx][:, :, idx]) @ g[:, idx].unsqueeze(-1)).squeeze(-1)


def waypoint_rows(
    barriers: list, q: torch.Tensor, kinematics
) -> tuple[torch.Tensor, torch.Tensor]:
    """Every barrier at every waypoint: values ``h`` (B, H, m) and ∇_q h (B, H, m, n)."""
    hs, gs = zip(*(bar.evaluate(q, kinematics) for bar in barriers), strict=True)
    return torch.stack(hs, -1), torch.stack(gs, -2)


def policy_scale(action_space, like: torch.Tensor) -> torch.Tensor:
    """Per-dimension ∂q/∂z of the action space (physical dims only), shaped ``(dim,)``."""
    return action_space.velocity_to_physical(like.new_ones(action_space.policy_dim))
