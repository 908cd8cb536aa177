"""A structured solver for the CBF-FM QP ``eq_fm_cbf_const`` in the next iterate y.

With y = z + (v + δ)Δτ the QP is, per sample,

    min_y  ‖y − y0‖² / (2Δτ²) + λ ‖D y‖²   s.t.  aᵀy ≥ b,   vmin ≤ D y ≤ vmax,

where y0 = z + vΔτ; with ``smooth_correction`` the smoothing acts on the correction
instead, λ ‖D (y − y0)‖², so an inactive barrier leaves the policy's chunk untouched.
Writing each joint's trajectory through its start and its
finite-difference velocities, y_j = o_j + T w_j (w_j = [y_1 or u_0, u_1 … u_{H−1}]),
the box becomes simple bounds on w and the smoothing a diagonal cost, joints decouple,
and only the barrier row couples them. We solve the KKT system with a primal-dual
active-set iteration over the bounds *and* the barrier row: each iteration is one
batched (B·n) H×H solve with two right-hand sides, after which the barrier multiplier
μ is a scalar Schur complement. Results agree with a generic QP solver (tests).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch

#: status codes in :class:`QPResult.status`
OPTIMAL, RELAXED, SINGULAR, MAX_ITER = 0, 1, 2, 3
STATUS_NAMES = {OPTIMAL: "optimal", RELAXED: "relaxed", SINGULAR: "singular_gradient", MAX_ITER: "fallback"}


@dataclass
class QPResult:
    """Solution ``y`` (B, H, n), barrier multiplier ``mu`` (B,), ``status`` (B,) codes,
    barrier ``slack`` (B,) (> 0 only when relaxed) and the active-set ``iterations``."""

    y: torch.Tensor
    mu: torch.Tensor
    status: torch.Tensor
    slack: torch.Tensor
    iterations: int
    active: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def warm_start(self) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The final active set (upper bounds, lower bounds, barrier row), to start the next solve."""
        return self.active


def project_halfspace(y0: torch.Tensor, a: torch.Tensor, b: torch.Tensor, eps: float = 1e-12) -> QPResult:
    """Closed form without terms (``eq_qp_sol``): y = y0 + ReLU(b − aᵀy0)/‖a‖² · a.

    A gradient with ‖a‖² < eps (Corollary 1's singular case) leaves y0 unchanged and is
    flagged SINGULAR when the constraint is violated.
    """
    gap = b - (a * y0).flatten(1).sum(1)
    norm2 = (a * a).flatten(1).sum(1)
    singular = norm2 < eps
    mu = torch.where(singular, torch.zeros_like(gap), torch.relu(gap) / norm2.clamp_min(eps))
    status = torch.where(singular & (gap > 0), SINGULAR, OPTIMAL)
    return QPResult(y0 + mu.view(-1, 1, 1) * a, mu, status, torch.zeros_like(mu), 0)


@lru_cache(maxsize=32)
def _structure(horizon: int, dt: float, dtau: float, weight: float, anchored: bool, smooth_first: bool = False):
    """T (y = o + T w), the Hessian P = TᵀT/Δτ² + 2λ S in w and its inverse, cached.

    ``smooth_first``: the smoothing also covers w₀, the first velocity from the robot state
    (anchored correction smoothing: a correction ramps up from the state instead of jumping)."""
    idx = np.arange(horizon)
    T = (idx[:, None] >= idx[None, :]).astype(np.float64) * dt
    if not anchored:
        T[:, 0] = 1.0
    S = np.ones(horizon)
    S[0] = 1.0 if anchored and smooth_first else 0.0
    P = T.T @ T / dtau**2 + 2.0 * weight * np.diag(S)
    arrays = T, P, np.linalg.inv(P)
    for array in arrays:  # shared by every solve through the cache: never updated in place
        array.setflags(write=False)
    return arrays


class ChunkQP:
    """Solver for ``eq_fm_cbf_const`` with optional smoothing and velocity box (batched).

    ``relax_weight`` ρ is used when the barrier row is incompatible with the box: the row
    becomes ``aᵀy + s ≥ b`` with cost ``ρ s²/2`` (status RELAXED), so the result is the
    box-feasible chunk closest to satisfying the barrier — never a crash or NaN. The
    iteration runs in float64 NumPy on the CPU: the problem is small and latency-bound.
    """

    def __init__(
        self,
        dt: float = 1.0,
        smoothing: float = 0.0,
        vmin: torch.Tensor | None = None,
        vmax: torch.Tensor | None = None,
        relax_weight: float = 1e8,
        max_iter: int = 60,
        tol: float = 1e-10,
        smooth_correction: bool = False,
    ) -> None:
        self.dt = float(dt)
        self.smoothing = float(smoothing)
        self.smooth_correction = bool(smooth_correction)
        # Per-joint velocity bounds (one value or n): fixed at construction, so that one solver can
        # serve concurrent solves; nothing of a solve is kept on the instance.
        self.vmin = None if vmin is None else _frozen(vmin)
        self.vmax = None if vmax is None else _frozen(vmax)
        self.relax_weight = float(relax_weight)
        self.max_iter = max_iter
        self.pdas_iters = 8  # plain primal-dual updates before the anti-cycling rule
        self.tol = tol

    def solve(
        self,
        y0: torch.Tensor,
        a: torch.Tensor,
        b: torch.Tensor,
        dtau: float,
        start: torch.Tensor | None = None,
        warm_start: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        primal: bool = False,
    ) -> QPResult:
        """Solve for y given y0 (B, H, n) and barrier rows ``a`` (B, H, n) or (B, m, H, n),
        ``b`` (B,) or (B, m); ``start`` (B, n) anchors the first velocity to the robot state.

        Several rows arise in the discrete condition's re-linearisations (cutting planes).
        ``warm_start`` is a previous result's active set (consecutive denoising steps are
        close, so the active-set iteration then usually stops after one or two solves).
        """
        B, H, n = y0.shape
        single = a.dim() == 3
        a4 = _np(a)[:, None] if single else _np(a)
        bb = _np(b).reshape(B, -1)
        m = a4.shape[1]
        # Rows in unit-norm form: feasible set and optimum are unchanged, and the slack weight ρ
        # and the stiffness test below no longer depend on the barrier's units (m² per degree…).
        row_norm = np.sqrt((a4 * a4).sum((2, 3)))  # (B, m)
        row_scale = np.where(row_norm > 0, 1.0 / np.where(row_norm > 0, row_norm, 1.0), 1.0)
        a4, bb = a4 * row_scale[..., None, None], bb * row_scale
        anchored = start is not None and self.vmin is not None
        T, P, P_inv = _structure(H, self.dt, float(dtau), self.smoothing, anchored, self.smooth_correction)
        y0j = _np(y0).transpose(0, 2, 1)  # (B, n, H)
        aj = a4.transpose(0, 1, 3, 2)  # (B, m, n, H)
        offset = _np(start)[:, :, None] if anchored else np.zeros((B, n, 1))
        c = (y0j - offset) @ T / dtau**2
        if self.smooth_correction and self.smoothing > 0:
            # λ‖D(y − y0)‖² = λ‖S(w − w0)‖² + const: only the linear term changes (w0: y0's velocities).
            c[..., 1:] += 2.0 * self.smoothing * np.diff(y0j, axis=-1) / self.dt
            if anchored:  # and the first velocity from the robot state
                c[..., 0] += 2.0 * self.smoothing * (y0j[..., 0] - offset[..., 0]) / self.dt
        e = aj @ T
        b_w = bb - (aj * offset[:, None]).sum((2, 3))
        has_box = self.vmin is not None
        lo, hi = self._bounds(n, H, anchored) if has_box else (None, None)

        singular = (e * e).sum((2, 3)) * row_norm**2 < 1e-20  # (B, m), in the rows' own units
        relaxed = self._infeasible(e, lo, hi, b_w) & ~singular if has_box else np.zeros((B, m), bool)
        soft_weight = 1.0 / self.relax_weight

        up, down, bar = self._initial_active(warm_start, B, n, H, m, has_box)
        tol = self.tol * (1.0 + float(np.abs(c).max()))
        bar_tol = tol * (1 + np.abs(b_w))
        eye_m = np.eye(m)
        rhs_free = np.concatenate([c[..., None], e.transpose(0, 2, 3, 1)], axis=-1)  # (B, n, H, 1+m)
        sol_free = P_inv @ rhs_free  # the solve of every joint without active bounds
        moving = np.ones(B, dtype=bool)
        handoff = None
        for iteration in range(1, self.max_iter + 1):
            act = up | down
            bounded = act.any(-1)  # (B, n): joints whose solve needs the active bounds
            sol = sol_free
            if has_box and bounded.any():
                sol = sol_free.copy()
                sol[bounded] = self._with_active_bounds(
                    act[bounded], np.where(up, hi, lo)[bounded], sol_free[bounded], P_inv
                )
            w1, w2 = sol[..., 0], sol[..., 1:].transpose(0, 3, 1, 2)
            s1 = (e * w1[:, None]).sum((2, 3))  # (B, m)
            S = np.einsum("brnh,bqnh->brq", e, w2)  # Schur complement of the rows
            if not has_box and m > 1:
                # Rows only: the dual is a small non-negative least-squares problem.
                mu = _rows_dual(S, b_w - s1, singular)
                w = w1 + np.einsum("bq,bqnh->bnh", mu, w2)
                s_rows = s1 + np.einsum("brq,bq->br", S, mu)
                moving[:] = False
                break
            stiff = np.diagonal(S, axis1=1, axis2=2)
            # A row stiffer than its slack (S_rr < 1/ρ) can only be met by moving far along
            # directions it barely sees: treat it as incompatible with the box.
            relaxed |= bar & (stiff < soft_weight) & ~singular
            use = bar & ~singular
            reg = np.where(relaxed, soft_weight, 1e-13 * (1 + stiff))
            if m == 1:
                mu = np.where(use, (b_w - s1) / np.where(use, S[:, :, 0] + reg, 1.0), 0.0)
            else:
                M = np.where(use[:, :, None] & use[:, None, :], S, 0.0) + eye_m * np.where(use, reg, 1.0)[:, None, :]
                mu = np.linalg.solve(M, np.where(use, b_w - s1, 0.0)[..., None])[..., 0]
                mu = np.where(use, mu, 0.0)
            w = w1 + np.einsum("bq,bqnh->bnh", mu, w2)
            s_rows = s1 + np.einsum("brq,bq->br", S, mu)
            new_bar = np.where(bar, mu > 0, s_rows < b_w - bar_tol) & ~singular
            moving = (new_bar != bar).any(1)
            if has_box:
                r = c + np.einsum("bq,bqnh->bnh", mu, e) - w @ P  # P is symmetric
                new_up = np.where(up, r > -tol, w > hi + tol)
                new_down = np.where(down, r < tol, w < lo - tol)
                if iteration > self.pdas_iters or primal:
                    new_up, new_down = _primal_rule(up, down, new_up, new_down, r, tol)
                moving |= (new_up != up).any((1, 2)) | (new_down != down).any((1, 2))
                up, down = new_up, new_down
            bar = new_bar
            if not moving.any():
                break
            if iteration == self.pdas_iters and not primal and 2 * moving.sum() < B:
                handoff = moving  # few samples left: finish them alone with the anti-cycling rule
                break
        y = (w @ T.T + offset).transpose(0, 2, 1)
        status = np.full(B, OPTIMAL, dtype=np.int64)
        status[relaxed.any(1)] = RELAXED
        violated = (a4 * y[:, None]).sum((2, 3)) < bb - tol * (1 + np.abs(bb))
        status[(singular & violated).any(1)] = SINGULAR
        slack = np.where(relaxed, np.maximum(b_w - s_rows, 0.0) * row_norm, 0.0).max(1)
        if handoff is None and moving.any():  # the active-set iteration cycled on these samples
            rows = moving & (status == OPTIMAL)
            status[rows] = MAX_ITER
            y, mu = self._fallback(y, mu, rows, P, T, c, e, b_w, lo, hi, offset)
        mu = mu * row_scale  # multipliers of the rows as given
        to = lambda x: torch.from_numpy(np.ascontiguousarray(x)).to(y0)  # noqa: E731
        result = QPResult(to(y), to(mu), torch.from_numpy(status), to(slack), iteration, (up, down, bar))
        if handoff is not None:
            self._finish_subset(result, handoff, y0, a, b, dtau, start)
        if single:
            result.mu = result.mu[:, 0]
        return result

    def _finish_subset(self, result: QPResult, moving: np.ndarray, y0, a, b, dtau, start) -> None:
        """Re-solve the still-moving samples from their current active sets; merge in place."""
        idx = np.flatnonzero(moving)
        t_idx = torch.from_numpy(idx)
        sub = self.solve(
            y0[t_idx], a[t_idx], b[t_idx], dtau,
            start=None if start is None else start[t_idx],
            warm_start=tuple(x[idx] for x in result.active), primal=True,
        )
        result.y[t_idx], result.status[t_idx], result.slack[t_idx] = sub.y, sub.status, sub.slack
        result.mu[t_idx] = sub.mu.reshape(len(idx), -1)
        for full, part in zip(result.active, sub.active, strict=True):
            full[idx] = part
        result.iterations += sub.iterations

    @staticmethod
    def _with_active_bounds(active: np.ndarray, bound: np.ndarray, free: np.ndarray, P_inv: np.ndarray) -> np.ndarray:
        """Solutions with the active bounds held, from the unbounded ones (rows: joints).

        With w = P⁻¹(r + E_A ν), holding w_A at its bounds needs (P⁻¹)_AA ν = bound − (P⁻¹r)_A:
        a system as small as the active set (padded to the largest one), not H × H.
        """
        count = active.sum(-1)
        kmax = int(count.max())
        order = np.argsort(~active, axis=-1, kind="stable")[:, :kmax]  # active positions first
        valid = np.arange(kmax)[None, :] < count[:, None]
        target = np.zeros((active.shape[0], kmax, free.shape[-1]))
        target[..., 0] = np.take_along_axis(bound, order, axis=-1)
        resid = np.where(valid[..., None], target - np.take_along_axis(free, order[..., None], axis=1), 0.0)
        G = P_inv[order[:, :, None], order[:, None, :]]
        G = np.where(valid[:, :, None] & valid[:, None, :], G, np.eye(kmax))
        nu = np.where(valid[..., None], np.linalg.solve(G, resid), 0.0)
        out = free + P_inv[:, order].transpose(1, 0, 2) @ nu
        out[..., 0] = np.where(active, bound, out[..., 0])  # held exactly, not up to round-off
        out[..., 1:] = np.where(active[..., None], 0.0, out[..., 1:])
        return out

    @staticmethod
    def _initial_active(warm_start, B: int, n: int, H: int, m: int, has_box: bool):
        up = np.zeros((B, n, H), dtype=bool)
        down = np.zeros_like(up)
        bar = np.zeros((B, m), dtype=bool)
        if warm_start is not None and warm_start[0].shape == (B, n, H):
            if has_box:
                up, down = warm_start[0].copy(), warm_start[1].copy()
            k = min(m, warm_start[2].shape[1])
            bar[:, :k] = warm_start[2][:, :k]
        return up, down, bar

    @staticmethod
    def _fallback(y, mu, rows, P, T, c, e, b_w, lo, hi, offset):
        """Re-solve the samples where the active-set iteration did not settle (rare).

        DAQP (a dual active-set method for small dense QPs) is deterministic: identical inputs
        give bit-identical solutions, which proxsuite does not guarantee between calls.
        """
        import qpsolvers
        from scipy.linalg import block_diag

        n, H = c.shape[1:]
        big_p = block_diag(*([P] * n))
        for i in np.flatnonzero(rows):
            sol = qpsolvers.solve_qp(
                big_p, -c[i].reshape(-1), G=-e[i].reshape(e.shape[1], -1), h=-b_w[i],
                lb=None if lo is None else lo.reshape(-1), ub=None if hi is None else hi.reshape(-1),
                solver="daqp",
            )
            if sol is not None:
                y[i] = (sol.reshape(n, H) @ T.T + offset[i]).T
                mu[i] = 0.0
        return y, mu

    def _bounds(self, n: int, H: int, anchored: bool) -> tuple[np.ndarray, np.ndarray]:
        return _box_bounds(self.vmin.tobytes(), self.vmin.size, self.vmax.tobytes(), self.vmax.size, n, H, anchored)

    @staticmethod
    def _infeasible(e: np.ndarray, lo: np.ndarray, hi: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Rows (B, m) that no box-feasible w can meet: max of eᵀw over the box < b."""
        with np.errstate(invalid="ignore"):
            best = np.where(e > 0, e * hi, e * lo)
        best = np.where(e == 0, 0.0, best)
        return best.sum((2, 3)) < b - 1e-9 * (1 + np.abs(b))


def _frozen(x) -> np.ndarray:
    out = np.array(x.detach().cpu() if isinstance(x, torch.Tensor) else x, dtype=np.float64).reshape(-1)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=64)
def _box_bounds(vmin: bytes, n_lo: int, vmax: bytes, n_hi: int, n: int, H: int, anchored: bool):
    """Bounds (n, H) on w: the per-joint box on every velocity, w₀ free unless anchored to the state; cached."""
    lo = np.broadcast_to(np.frombuffer(vmin).reshape(n_lo, 1), (n, H)).copy()
    hi = np.broadcast_to(np.frombuffer(vmax).reshape(n_hi, 1), (n, H)).copy()
    if not anchored:
        lo[:, 0], hi[:, 0] = -np.inf, np.inf
    for array in (lo, hi):  # shared through the cache: never updated in place
        array.setflags(write=False)
    return lo, hi


def _primal_rule(up, down, new_up, new_down, r, tol):
    """Anti-cycling after the primal-dual phase: a sample that adds bounds releases none, and
    one that adds none releases only its worst-signed multiplier (primal active-set steps)."""
    adding = ((new_up & ~up) | (new_down & ~down)).any((1, 2))
    score = np.where(up, -r, np.where(down, r, -np.inf)).reshape(r.shape[0], -1)
    worst = score.argmax(1)
    release = np.zeros_like(score, dtype=bool)
    release[np.arange(r.shape[0]), worst] = (score.max(1) > tol) & ~adding
    release = release.reshape(up.shape)
    keep_up = (up & ~release) | (new_up & ~up)
    keep_down = (down & ~release) | (new_down & ~down)
    return keep_up, keep_down


def _rows_dual(S: np.ndarray, gap: np.ndarray, singular: np.ndarray) -> np.ndarray:
    """ν ≥ 0 minimising ½νᵀSν − gapᵀν per sample (Lawson–Hanson NNLS on S's Cholesky factor)."""
    from scipy.optimize import nnls

    B, m = gap.shape
    mu = np.zeros((B, m))
    for i in range(B):
        keep = ~singular[i]
        if not keep.any():
            continue
        Si = S[i][np.ix_(keep, keep)]
        L = np.linalg.cholesky(Si + np.eye(int(keep.sum())) * 1e-12 * (1 + np.trace(Si)))
        mu[i, keep] = nnls(L.T, np.linalg.solve(L, gap[i, keep]))[0]
    return mu


def _np(x: torch.Tensor) -> np.ndarray:
    return x.detach().to("cpu", torch.float64).numpy()
