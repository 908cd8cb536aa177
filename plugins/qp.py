"""A structured solver for the CBF-FM QP ``eq_fm_cbf_const`` in the next iterate y.

With y = z + (v + δ)Δτ the QP is, per sample,

    min_y  ‖y − y0‖² / (2Δτ²) + λ ‖D y‖²   s.t.  aᵀy ≥ b,   vmin ≤ D y ≤ vmax,

where y0 = z + vΔτ; with ``smooth_correction`` the smoothing acts on the correction
instead, λ ‖D (y − y0)‖², so an inactive barrier leaves the policy's chunk untouched, and with
``anchor_correction`` D also holds the correction's first difference from zero, δ₀/dt (the robot
is where it is: a correction ramps up from the current state instead of shifting the whole chunk,
first waypoint included, to where the servos cannot follow).
Writing each joint's trajectory through its start and its
finite-difference velocities, y_j = o_j + T w_j (w_j = [y_1 or u_0, u_1 … u_{H−1}]),
the box becomes simple bounds on w and the smoothing a diagonal cost, joints decouple,
and only the barrier row couples them. We solve the KKT system with a primal-dual
active-set iteration over the bounds *and* the barrier row: each iteration is one banded
solve of every joint with its active bounds held (:func:`_held_bounds`: in the positions the
metric is tridiagonal, and held velocities merge waypoints into blocks), with 1 + m right-hand
sides, after which the barrier multiplier μ is a scalar Schur complement (an m × m dual for m
rows). Results agree with a generic QP solver (tests).

Without a box the problem is a projection in the metric K = I/Δτ² + 2λDᵀD, tridiagonal per
joint: y = y_free + Σ_r μ_r K⁻¹a_r with the rows' multipliers from their Schur complement
S_rq = a_rᵀK⁻¹a_q (``eq_fm_cbf_const``; ``eq_qp_sol`` when λ = 0 and one row). :class:`CutRows`
solves it with O(H) banded solves, once per row: the cutting planes of a denoising step only add
rows, so a cut costs one banded solve and an m × m dual instead of a re-solve of every row.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import torch
from scipy.linalg import lapack
from scipy.optimize import nnls  # at import: a first import inside a solve costs it ~0.2–0.4 s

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
    mu = torch.where(singular, 0.0, torch.relu(gap) / norm2.clamp_min(eps))
    status = torch.where(singular & (gap > 0), SINGULAR, OPTIMAL)
    return QPResult(y0 + mu.view(-1, 1, 1) * a, mu, status, torch.zeros_like(mu), 0)


@lru_cache(maxsize=32)
def _structure(horizon: int, dt: float, dtau: float, weight: float, anchored: bool, smooth_first: bool = False):
    """T (y = o + T w), the Hessian P = TᵀT/Δτ² + 2λ S in w and its inverse, cached.

    ``smooth_first``: the smoothing also covers w₀ — the first velocity from the robot state when
    ``anchored``, else the first waypoint's correction over dt (anchored correction smoothing: a
    correction ramps up from the state instead of jumping)."""
    idx = np.arange(horizon)
    T = (idx[:, None] >= idx[None, :]).astype(np.float64) * dt
    if not anchored:
        T[:, 0] = 1.0
    S = np.ones(horizon)
    S[0] = _first_smoothing(anchored, smooth_first, dt)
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
        anchor_correction: bool = True,
        smooth_prediction: bool = False,
    ) -> None:
        self.dt = float(dt)
        self.smoothing = float(smoothing)
        self.smooth_correction = bool(smooth_correction)
        # λ‖D x̂₁‖² on the flow's prediction x̂₁ = z + (1 − τ)(v + δ) of the final chunk, with the correction
        # measured there too, ½‖x̂₁' − x̂₁‖²: in y (÷ (1 − τ)²) the metric K = I/Δτ² + 2(λ/Δτ²)DᵀD about the
        # centre o = (1 − Δτ/(1 − τ)) z (:meth:`rows`), the same filter (I + 2λDᵀD)⁻¹ of the prediction at
        # every step count (the chunk form's weight relative to the correction is 2λΔτ²). Box-free only.
        self.smooth_prediction = bool(smooth_prediction)
        if self.smooth_prediction and (self.smooth_correction or vmin is not None or vmax is not None):
            raise ValueError("ChunkQP(smooth_prediction=True): needs a box-free QP and the chunk's own smoothing")
        self.smooth_first = self.smooth_correction and bool(anchor_correction)  # δ₀/dt is smoothed too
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
        centre: torch.Tensor | None = None,
    ) -> QPResult:
        """Solve for y given y0 (B, H, n) and barrier rows ``a`` (B, H, n) or (B, m, H, n),
        ``b`` (B,) or (B, m); ``start`` (B, n) anchors the first velocity to the robot state.

        Several rows arise in the discrete condition's re-linearisations (cutting planes).
        ``warm_start`` is a previous result's active set (consecutive denoising steps are
        close, so the active-set iteration then usually stops after one or two solves).
        """
        B, H, n = y0.shape
        single = a.dim() == 3
        if self.vmin is None:  # no box: a projection with banded solves (CutRows)
            cuts = self.rows(y0, dtau, warm_start=warm_start, centre=centre)
            for a_r, b_r in zip([a] if single else a.unbind(1), b.reshape(B, -1).unbind(1), strict=True):
                cuts.add(a_r, b_r)
            result = cuts.solve()
            if not single:
                result.mu = result.mu.reshape(B, -1)
            return result
        a4 = _np(a)[:, None] if single else _np(a)
        bb = _np(b).reshape(B, -1)
        m = a4.shape[1]
        # Rows in unit-norm form: feasible set and optimum are unchanged, and the slack weight ρ
        # and the stiffness test below no longer depend on the barrier's units (m² per degree…).
        row_norm = np.sqrt((a4 * a4).sum((2, 3)))  # (B, m)
        row_scale = 1.0 / np.where(row_norm > 0, row_norm, 1.0)
        a4, bb = a4 * row_scale[..., None, None], bb * row_scale
        anchored = start is not None and self.vmin is not None
        T, P, P_inv = _structure(H, self.dt, float(dtau), self.smoothing, anchored, self.smooth_first)
        y0j = _np(y0).transpose(0, 2, 1)  # (B, n, H)
        aj = a4.transpose(0, 1, 3, 2)  # (B, m, n, H)
        offset = _np(start)[:, :, None] if anchored else np.zeros((B, n, 1))
        c = (y0j - offset) @ T / dtau**2
        if self.smooth_correction and self.smoothing > 0:
            # λ‖D(y − y0)‖² = λ‖S(w − w0)‖² + const: only the linear term changes (w0: y0's velocities).
            c[..., 1:] += (2.0 * self.smoothing / self.dt) * (y0j[..., 1:] - y0j[..., :-1])
            if self.smooth_first:  # and the first velocity from the robot state, or the first waypoint
                first = (y0j[..., 0] - offset[..., 0]) / self.dt if anchored else y0j[..., 0] / self.dt**2
                c[..., 0] += 2.0 * self.smoothing * first
        e = aj @ T
        b_w = bb - (aj * offset[:, None]).sum((2, 3))
        lo, hi = self._bounds(n, H, anchored)

        singular = (e * e).sum((2, 3)) * row_norm**2 < 1e-20  # (B, m), in the rows' own units
        infeasible = self._infeasible(e, lo, hi, b_w) & ~singular
        relaxed = infeasible
        soft_weight = 1.0 / self.relax_weight

        tol = self.tol * (1.0 + float(np.abs(c).max()))
        bar_tol = tol * (1 + np.abs(b_w))
        eye_m = np.eye(m)
        rhs_free = np.concatenate([c[..., None], e.transpose(0, 2, 3, 1)], axis=-1)  # (B, n, H, 1+m)
        rhs_rows = rhs_free.reshape(B, n * H, m + 1)
        e_rows = e.reshape(B, m, n * H)
        coef = np.ones((B, m + 1, 1))  # [1, μ]: w = sol·coef, the rows' values and r likewise
        sol_free = None  # the solve of every joint without active bounds, when first needed
        nonsingular = ~singular
        hi_tol, lo_tol = hi + tol, lo - tol
        first = 1
        if warm_start is not None and warm_start[0].shape == (B, n, H):
            up, down, bar = _initial_active(warm_start, m)
        else:  # cold: the first iteration's update from no active bound or row (w = P⁻¹c), without its pass
            sol_free = (P_inv @ rhs_free).reshape(B, n * H, m + 1)
            w_free = sol_free[:, :, 0].reshape(B, n, H)
            up, down = w_free > hi_tol, w_free < lo_tol
            bar = ((e_rows @ sol_free[:, :, :1])[:, :, 0] < b_w - bar_tol) & nonsingular
            first = min(2, self.max_iter)  # the loop still runs once with max_iter=1
        moving = np.ones(B, dtype=bool)
        handoff = None
        for iteration in range(first, self.max_iter + 1):
            act = up | down
            if act.any():  # the joints' solves with their active bounds held, all joints in one chain
                sol = _held_bounds(act.reshape(-1, H), np.where(up, hi, lo).reshape(-1, H),
                                   rhs_free.reshape(-1, H, m + 1), self.dt, float(dtau), self.smoothing, anchored,
                                   self.smooth_first).reshape(B, n * H, m + 1)
            else:
                if sol_free is None:
                    sol_free = (P_inv @ rhs_free).reshape(B, n * H, m + 1)
                sol = sol_free
            rows_at = e_rows @ sol  # (B, m, 1 + m): the rows at w1 (the first column), their Schur complement S
            s1, S = rows_at[:, :, 0], rows_at[:, :, 1:]
            stiff = np.diagonal(S, axis1=1, axis2=2)
            # A row stiffer than its slack (S_rr < 1/ρ) can only be met by moving far along
            # directions it barely sees: treat it as incompatible with the box.
            use = bar & nonsingular
            # (for the bounds held now: a row the held bounds leave no free direction is met again once they move)
            relaxed = infeasible | (use & (stiff < soft_weight))
            reg = np.where(relaxed, soft_weight, 1e-13 * stiff)
            rows_exact = m > 1 and (iteration > self.pdas_iters or primal)
            if m == 1:
                mu = np.where(use, (b_w - s1) / np.where(use, S[:, :, 0] + reg, 1.0), 0.0)
            elif rows_exact:
                # Anti-cycling for the rows (the primal-dual row updates can cycle among them): their
                # exact multipliers for the bounds held, the rows-only dual with the relaxed rows' slack.
                mu = _rows_dual(S + eye_m * np.where(relaxed, soft_weight, 0.0)[:, None, :], b_w - s1, singular)
            else:
                M = np.where(use[:, :, None] & use[:, None, :], S, 0.0) + eye_m * np.where(use, reg, 1.0)[:, None, :]
                mu = np.linalg.solve(M, np.where(use, b_w - s1, 0.0)[..., None])[..., 0]
                mu = np.where(use, mu, 0.0)
            coef[:, 1:, 0] = mu
            w = (sol @ coef).reshape(B, n, H)
            s_rows = (rows_at @ coef)[:, :, 0]
            new_bar = (mu > 0) if rows_exact else np.where(bar, mu > 0, s_rows < b_w - bar_tol)
            new_bar &= nonsingular
            moving = (new_bar != bar).any(1)
            r = (rhs_rows @ coef).reshape(B, n, H) - w @ P  # c + Σ μ_r e_r − Pw (P is symmetric)
            new_up = np.where(up, r > -tol, w > hi_tol)
            new_down = np.where(down, r < tol, w < lo_tol)
            if iteration > self.pdas_iters or primal:
                new_up, new_down = _primal_rule(up, down, new_up, new_down, r, tol)
            moving |= ((new_up != up) | (new_down != down)).reshape(B, -1).any(1)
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
        if singular.any():
            violated = (a4 * y[:, None]).sum((2, 3)) < bb - tol * (1 + np.abs(bb))
            status[(singular & violated).any(1)] = SINGULAR
        slack = np.where(relaxed, np.maximum(b_w - s_rows, 0.0) * row_norm, 0.0).max(1)
        if handoff is None and moving.any():  # the active-set iteration cycled on these samples
            rows = moving & (status == OPTIMAL)
            status[rows] = MAX_ITER
            y, mu = self._fallback(y, mu, rows, P, T, c, e, b_w, lo, hi, offset)
        mu = mu * row_scale  # multipliers of the rows as given
        if handoff is None:
            return _result(y0, y, mu[:, 0] if single else mu, status, slack, iteration, (up, down, bar))
        result = _result(y0, y, mu, status, slack, iteration, (up, down, bar))
        self._finish_subset(result, handoff, y0, a, b, dtau, start)
        if single:
            result.mu = result.mu[:, 0]
        return result

    def rows(
        self,
        y0: torch.Tensor,
        dtau: float,
        start: torch.Tensor | None = None,
        warm_start: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        pinned: tuple[int, ...] = (),
        centre: torch.Tensor | None = None,
    ) -> CutRows:
        """An empty set of barrier rows for the QP at y0 (B, H, n): add cutting planes one at a time
        with :meth:`CutRows.add` and solve with every row so far (:meth:`CutRows.solve`).

        ``pinned``: waypoints held at y0's values (a sampler's inpainted start and goal); box-free only.
        ``centre``: with ``smooth_prediction``, o = (1 − Δτ/(1 − τ)) z, about which y is smoothed."""
        if pinned and self.vmin is not None:
            raise ValueError("ChunkQP.rows(pinned=...): pinned waypoints need a box-free QP")
        if self.smooth_prediction and centre is None:
            raise ValueError("ChunkQP(smooth_prediction=True): pass centre=, (1 − Δτ/(1 − τ)) z")
        return CutRows(self, y0, dtau, start, warm_start, pinned, None if centre is None else _np(centre))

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


class CutRows:
    """The barrier rows of one QP (one denoising step's cutting planes), solved as they grow.

    Without a box (``eq_fm_cbf_const`` with smoothing only, or no terms) the QP in y is the
    projection of y_free — y0 for the correction smoothing or none, K⁻¹y0/Δτ² for the chunk
    smoothing λ‖Dy‖² — in the metric K = I/Δτ² + 2λDᵀD (tridiagonal per joint), so
    y = y_free + Σ_r μ_r K⁻¹a_r. Each row's K⁻¹a_r (one O(H) banded solve per joint) and its
    entries of S_rq = a_rᵀK⁻¹a_q are computed once, when the row is added; a solve is then the
    m × m dual: μ = ReLU(gap)/S for one row (``eq_qp_sol`` in the metric K), non-negative least
    squares for several. The active-set rules of :meth:`ChunkQP.solve` (unit-norm rows, the
    singular and relaxed rows, the warm-started row activity at the tolerance) are kept, so
    results agree with the dense solve (tests). With a box every solve is the active-set
    iteration over all rows, warm-started from the previous one.

    ``pinned`` waypoints are held at y0's values (equality constraints E_Pᵀy = y0_P): the metric's
    inverse becomes K_P⁻¹ = K⁻¹ − W G⁻¹ Wᵀ with W = K⁻¹E_P, G = E_PᵀW (p × p), so the smoothing
    sees the chunk the sampler returns, ends included, and a row's part on them is a constant.
    """

    def __init__(self, qp: ChunkQP, y0: torch.Tensor, dtau: float, start: torch.Tensor | None,
                 warm_start: tuple[np.ndarray, np.ndarray, np.ndarray] | None, pinned: tuple[int, ...] = (),
                 centre: np.ndarray | None = None) -> None:
        self.qp, self.y0, self.dtau, self.start, self.warm = qp, y0, float(dtau), start, warm_start
        self.centre = centre
        self.pinned = np.array(sorted({i % y0.shape[1] for i in pinned}), dtype=np.intp)
        self.a: list[torch.Tensor] = []  # rows as given (B, H, n) and their bounds (B,)
        self.b: list[torch.Tensor] = []
        self._y_free: np.ndarray | None = None  # the box-free solve's state, set up on first use
        self._positive: np.ndarray | None = None  # rows with μ > 0 in the last box-free solve

    def _setup(self) -> None:
        """y_free, the tolerance and the row storage of the box-free solve (once per QP)."""
        qp, y = self.qp, _np(self.y0)
        weight = qp.smoothing / self.dtau**2 if qp.smooth_prediction else qp.smoothing
        self._factor = _tridiagonal(y.shape[1], qp.dt, self.dtau, weight, qp.smooth_first)
        chunk_smoothing = qp.smoothing > 0 and not qp.smooth_correction
        pins = tuple(self.pinned.tolist()) if len(self.pinned) else ()
        self._held = _pin_reach(*(x.tobytes() for x in self._factor), pins) if pins else None
        u = y if self.centre is None else y - self.centre  # smoothed about the centre o: y = o + u
        self._y_free = self._kinv(u) / self.dtau**2 if chunk_smoothing else u
        if self._held is not None:
            self._y0_pinned = y[:, self.pinned]
            if chunk_smoothing:  # + W G⁻¹ u_P: the free waypoints' pull to the pins
                self._y_free += self._held @ u[:, self.pinned]
                self._y_free[:, self.pinned] = u[:, self.pinned]
        if self.centre is not None:
            self._y_free += self.centre
        B, H, n = y.shape
        self._tol = qp.tol * (1.0 + float(np.abs(_linear_term(H, qp.dt, self.dtau, qp.smoothing, qp.smooth_correction,
                                                                  qp.smooth_first) @ u).max()))
        # ‖Tᵀa‖ ≥ ‖a‖·min(1, dt)/2 (T's inverse is a difference matrix of norm ≤ 2/min(1, dt)): rows
        # above this norm cannot fail the singularity test, which is evaluated only below it.
        self._sure_norm2 = 4e-20 / min(1.0, qp.dt) ** 2
        capacity = 8  # rows: doubled when a QP has more (ChunkQP.solve with many rows)
        self._units, self._k_units = np.empty((2, B, capacity, H, n))  # unit-norm rows, K⁻¹ of them
        self._S = np.empty((B, capacity, capacity))
        self._rows = np.empty((5, B, capacity))  # per row: bound, aᵀy_free, scale, norm (unit rows); singular
        self._flat_views()

    def _flat_views(self) -> None:
        """The rows and y_free with each chunk flattened (views): their products are single matmuls."""
        B, cap = self._S.shape[:2]
        self._units_flat = self._units.reshape(B, cap, -1)
        self._k_units_flat = self._k_units.reshape(B, cap, -1)
        self._y_free_col = self._y_free.reshape(B, -1, 1)

    def _grow(self) -> None:
        """Twice the row storage, the rows so far copied over."""
        m = self._S.shape[1]
        units, k_units = np.empty((2, *self._units.shape[:1], 2 * m, *self._units.shape[2:]))
        S, rows = np.empty((self._S.shape[0], 2 * m, 2 * m)), np.empty((5, self._rows.shape[1], 2 * m))
        units[:, :m], k_units[:, :m], S[:, :m, :m], rows[:, :, :m] = self._units, self._k_units, self._S, self._rows
        self._units, self._k_units, self._S, self._rows = units, k_units, S, rows
        self._flat_views()

    def __len__(self) -> int:
        return len(self.a)

    def _kinv(self, x: np.ndarray) -> np.ndarray:
        """K⁻¹x, or K_P⁻¹x with pinned waypoints (zero there): O(H) banded solves either way."""
        u = _kinv(self._factor, x)
        if self._held is not None:
            u = u - self._held @ u[:, self.pinned]
            u[:, self.pinned] = 0.0
        return u

    def add(self, a: torch.Tensor, b: torch.Tensor) -> None:
        """Add the row aᵀy ≥ b (``a`` (B, H, n), ``b`` (B,)); rows never change once added."""
        self.a.append(a)
        self.b.append(b)
        if self._y_free is None:  # with a box too: the box-free solve is tried first (:meth:`_solve_boxed`)
            self._setup()
        m = len(self.a) - 1
        a_np, b_np = _np(a), _np(b).reshape(-1)
        if len(self.pinned):  # the row on the pinned waypoints is a constant: moved into the bound
            b_np = b_np - (a_np[:, self.pinned] * self._y0_pinned).sum((1, 2))
            a_np = a_np.copy()  # _np may share the caller's memory
            a_np[:, self.pinned] = 0.0
        B = a_np.shape[0]
        if m == self._S.shape[1]:
            self._grow()
        if B == 1:  # one chunk (batch 1, the real-time case): its row's scalars as Python floats
            flat = a_np.reshape(-1)
            norm2 = float(flat @ flat)
            norm = math.sqrt(norm2)
            scale = 1.0 / norm if norm > 0 else 1.0
            unit = self._units[:, m]
            np.multiply(a_np, scale, out=unit)
            if self._held is None and unit.shape[1] > 1:  # K⁻¹ of the chunk's joints: one banded solve
                self._k_units[0, m] = lapack.dpttrs(*self._factor, unit[0])[0]
            else:
                self._k_units[:, m] = self._kinv(unit)
            cross = self._units_flat[0, : m + 1] @ self._k_units_flat[0, m]
            self._S[0, m, : m + 1] = cross
            self._S[0, : m + 1, m] = cross
            singular = norm2 < self._sure_norm2 and bool(_t_norm2(a_np, self.qp.dt)[0] < 1e-20)
            self._rows[:, 0, m] = (float(b_np[0]) * scale, float(self._units_flat[0, m] @ self._y_free_col[0, :, 0]),
                                   scale, norm, float(singular))
            return
        flat = a_np.reshape(B, 1, -1)
        norm2 = (flat @ flat.transpose(0, 2, 1))[:, 0, 0]
        norm = np.sqrt(norm2)
        scale = 1.0 / np.where(norm > 0, norm, 1.0)  # 1 for a zero row
        unit = self._units[:, m]
        np.multiply(a_np, scale[:, None, None], out=unit)
        k_unit = self._k_units[:, m]
        k_unit[...] = self._kinv(unit)
        cross = (self._units_flat[:, : m + 1] @ self._k_units_flat[:, m, :, None])[..., 0]
        self._S[:, m, : m + 1] = cross
        self._S[:, : m + 1, m] = cross
        row = self._rows[:, :, m]
        row[0] = b_np * scale
        row[1] = (self._units_flat[:, m, None] @ self._y_free_col)[:, 0, 0]
        row[2], row[3], row[4] = scale, norm, 0.0
        small = norm2 < self._sure_norm2
        if small.any():
            row[4, small] = _t_norm2(a_np[small], self.qp.dt) < 1e-20

    def solve(self) -> QPResult:
        """The QP with every row added so far; ``mu`` is (B,) for one row, (B, m) for several."""
        result = self._solve_boxed(True) if self.qp.vmin is not None else self._solve_rows()
        self.warm = result.warm_start()
        return result

    def terms_only(self) -> QPResult:
        """The QP without a barrier row (the row 0 ≥ −1, always met): where the terms alone put y."""
        if self._y_free is None:
            self._setup()
        if self.qp.vmin is not None:
            result = self._solve_boxed(False)
        else:
            B = self._y_free.shape[0]
            zero = np.zeros(B)
            result = _result(self.y0, self._y_free, zero, np.full(B, OPTIMAL), zero, 1, self._active(B, 1, None))
        self.warm = result.warm_start()
        return result

    def _solve_boxed(self, with_rows: bool) -> QPResult:
        """The QP with the box (``with_rows``: and every row so far; else the terms alone). The box-free solve
        first, for the samples whose last solve held no bound: where its y lies in the box (every velocity,
        from the state when anchored, within [vmin, vmax]), meets its rows unrelaxed and no row is near
        singular, it is the boxed optimum itself (the QP is strictly convex: the box-free optimum, feasible
        for the box, is optimal with it; the bounds' multipliers are zero). A risky chunk's last step holds
        no bound of the recipes' boxes, so its cuts cost a banded solve and an m × m dual each instead of the
        active-set iteration. The other samples take :meth:`ChunkQP.solve`, warm-started as before."""
        qp, y0, warm = self.qp, self.y0, self.warm
        B, H, n = y0.shape
        m = len(self.a) if with_rows else 1
        take = np.zeros(B, dtype=bool)
        if warm is None or warm[0].shape != (B, n, H):
            take[:] = True
        else:
            take = ~(warm[0].any((1, 2)) | warm[1].any((1, 2)))
        free = None
        if take.any():
            if with_rows:
                free = self._solve_rows()
                y = self._y_last
                stiff = np.diagonal(self._S[:, :m, :m], axis1=1, axis2=2)
                norm = self._rows[3, :, :m]
                # the box path's tests: rows stiffer than their slack are relaxed, near-zero rows (in its w, where
                # an anchored first velocity scales by dt) singular: both left to it
                take &= ((free.status.numpy() == OPTIMAL) & (stiff >= 1.0 / qp.relax_weight).all(1)
                         & (norm * norm >= self._sure_norm2 / min(1.0, qp.dt) ** 2).all(1))
            else:
                y = self._y_free
            take &= self._in_box(y)
        if take.all():
            if free is None:
                zero = np.zeros(B)
                return _result(y0, y, zero, np.full(B, OPTIMAL), zero, 1, self._active(B, 1, None))
            bar = free.active[2] if m == 1 else free.mu.numpy() > 0
            free.active = self._active(B, m, bar)
            return free
        if with_rows:
            a = self.a[0] if m == 1 else torch.stack(self.a, 1)
            b = self.b[0] if m == 1 else torch.stack(self.b, 1)
        else:
            a, b = torch.zeros_like(y0), torch.full_like(y0[:, 0, 0], -1.0)
        rest = np.flatnonzero(~take)
        if rest.size == B:
            return qp.solve(y0, a, b, self.dtau, start=self.start, warm_start=warm)
        idx = torch.from_numpy(rest)
        part = qp.solve(y0[idx], a[idx], b[idx], self.dtau, start=None if self.start is None else self.start[idx],
                        warm_start=None if warm is None else tuple(x[rest] for x in warm))
        if free is None:  # (a copy: the result is written to below, y is the QP's own y_free)
            zero = np.zeros(B)
            free = _result(y0, y.copy(), zero, np.full(B, OPTIMAL), zero, 1, self._active(B, 1, None))
        else:
            free.active = self._active(B, m, free.active[2] if m == 1 else free.mu.numpy() > 0)
        free.y[idx], free.mu[idx], free.status[idx], free.slack[idx] = part.y, part.mu, part.status, part.slack
        for full, sub in zip(free.active, part.active, strict=True):
            full[rest] = sub
        free.iterations = max(free.iterations, part.iterations)
        return free

    def _in_box(self, y: np.ndarray) -> np.ndarray:
        """Per sample (B,): whether y (B, H, n) keeps every velocity bound of the box (the first velocity from
        the state when anchored, else free), exactly."""
        B, H, n = y.shape
        lo, hi = self.qp._bounds(n, H, self.start is not None)
        if self.start is None:
            w = np.diff(y, axis=1) / self.qp.dt
            lo, hi = lo[:, 1:], hi[:, 1:]
        else:
            w = np.diff(y, axis=1, prepend=_np(self.start)[:, None]) / self.qp.dt
        return ((w >= lo.T) & (w <= hi.T)).reshape(B, -1).all(1)

    def _active(self, B: int, m: int, bar: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The active set a solve reports: no bounds (no box), the rows ``bar`` (inactive when None)."""
        H, n = self._y_free.shape[1:]
        no_bounds = np.zeros((B, n, H), dtype=bool)
        return no_bounds, no_bounds.copy(), np.zeros((B, m), dtype=bool) if bar is None else bar

    def _solve_rows(self) -> QPResult:
        """The box-free dual: one row in closed form, several on their Schur complement (active-set
        steps from the last solve's active rows, the NNLS where those do not settle)."""
        m = len(self.a)
        if self._S.shape[0] == 1:
            return self._solve_one_row() if m == 1 else self._solve_chunk_rows(m)
        S = self._S[:, :m, :m]
        b_w, s_free, scale, norm, singular = self._rows[:, :, :m]
        singular = singular > 0
        B = b_w.shape[0]
        gap = b_w - s_free
        relaxed = None
        H, n = self._y_free.shape[1:]
        bar = np.zeros((B, m), dtype=bool)  # the rows' activity of the warm start (no bounds without a box)
        warm = self.warm
        if warm is not None and warm[0].shape == (B, n, H):
            k = min(m, warm[2].shape[1])
            bar[:, :k] = warm[2][:, :k]
        if m == 1:
            # What the active-set iteration settles on: a row violated beyond the tolerance becomes
            # active; one violated within it stays as the warm start had it.
            bar = ~singular & ((gap > self._tol * (1 + np.abs(b_w))) | (bar & (gap > 0)))
            stiff = S[:, :, 0]
            soft = 1.0 / self.qp.relax_weight
            relaxed = bar & (stiff < soft)  # stiffer than its slack: relaxed
            reg = np.where(relaxed, soft, 1e-13 * stiff)
            mu = np.zeros((B, 1))
            np.divide(gap, stiff + reg, out=mu, where=bar)
            y = self._y_free + mu[:, :, None] * self._k_units[:, 0]
        else:  # the rows' activity stays the warm start's, as in the active-set iteration's rows-only exit
            mu = _rows_dual(S, gap, singular, guess=self._guess(m))
            y = self._y_free + (mu[:, None] @ self._k_units_flat[:, :m]).reshape(B, H, n)
        status = np.full(B, OPTIMAL, dtype=np.int64)
        slack = np.zeros(B)
        if relaxed is not None and relaxed.any():
            status[relaxed.any(1)] = RELAXED
            s_rows = s_free + np.einsum("brq,bq->br", S, mu)
            slack = np.where(relaxed, np.maximum(b_w - s_rows, 0.0) * norm, 0.0).max(1)
        if singular.any():
            violated = np.einsum("brhn,bhn->br", self._units[:, :m], y) < b_w - self._tol * (1 + np.abs(b_w))
            status[(singular & violated).any(1)] = SINGULAR
        self._positive = mu > 0
        self._y_last = y
        mu = mu * scale  # multipliers of the rows as given
        return _result(self.y0, y, mu[:, 0] if m == 1 else mu, status, slack, 1, self._active(B, m, bar))

    def _solve_one_row(self) -> QPResult:
        """:meth:`_solve_rows` for one chunk and one row (every step's first cut at batch 1), by Python scalars:
        the same rules, operations and results."""
        bound, s_free, scale, norm, singular = self._rows[:, 0, 0].tolist()
        g, stiff = bound - s_free, float(self._S[0, 0, 0])
        warm = self.warm
        was = warm is not None and warm[0].shape == (1, *self._y_free.shape[:0:-1]) and warm[2].shape[1] > 0 \
            and bool(warm[2][0, 0])
        held = not singular and (g > self._tol * (1 + abs(bound)) or (was and g > 0))
        soft = 1.0 / self.qp.relax_weight
        stiffer = held and stiff < soft  # stiffer than its slack: relaxed
        value = g / (stiff + (soft if stiffer else 1e-13 * stiff)) if held else 0.0
        y = self._y_free + value * self._k_units[:, 0]
        status, slack = OPTIMAL, 0.0
        if stiffer:
            status, slack = RELAXED, max(bound - (s_free + stiff * value), 0.0) * norm
        if singular and float(self._units_flat[0, 0] @ y.reshape(-1)) < bound - self._tol * (1 + abs(bound)):
            status = SINGULAR
        self._positive = np.array([[value > 0]])
        self._y_last = y
        return _result(self.y0, y, np.array([value * scale]), np.array([status]), np.array([slack]), 1,
                       self._active(1, 1, np.array([[held]])))

    def _solve_chunk_rows(self, m: int) -> QPResult:
        """:meth:`_solve_rows` for one chunk and several rows: the same dual (:func:`_chunk_dual`) and rules."""
        b_w, s_free, scale, _, singular = self._rows[:, 0, :m]
        singular = singular > 0
        last = self._positive
        guess = None
        if last is not None:
            guess = np.ones(m, dtype=bool)
            guess[: last.shape[1]] = last[0]
        mu = _chunk_dual(self._S[0, :m, :m], b_w - s_free, singular, guess)
        y = self._y_free + (mu @ self._k_units_flat[0, :m]).reshape(self._y_free.shape)
        status = OPTIMAL
        if singular.any():
            violated = self._units_flat[0, :m] @ y.reshape(-1) < b_w - self._tol * (1 + np.abs(b_w))
            if (singular & violated).any():
                status = SINGULAR
        H, n = self._y_free.shape[1:]
        bar = np.zeros((1, m), dtype=bool)  # the rows' activity of the warm start, as in :meth:`_solve_rows`
        warm = self.warm
        if warm is not None and warm[0].shape == (1, n, H):
            k = min(m, warm[2].shape[1])
            bar[:, :k] = warm[2][:, :k]
        self._positive = (mu > 0)[None]
        self._y_last = y
        return _result(self.y0, y, (mu * scale)[None], np.array([status]), np.zeros(1), 1, self._active(1, m, bar))

    def _guess(self, m: int) -> np.ndarray | None:
        """The rows likely active in a solve with m rows: those of the last solve, and the rows added since."""
        last = self._positive
        if last is None:
            return None
        guess = np.ones((last.shape[0], m), dtype=bool)
        guess[:, : last.shape[1]] = last
        return guess


def _result(like: torch.Tensor, y: np.ndarray, mu: np.ndarray, status: np.ndarray, slack: np.ndarray,
            iterations: int, active: tuple[np.ndarray, np.ndarray, np.ndarray]) -> QPResult:
    """A QPResult with y, mu and slack as tensors of ``like``'s dtype and device."""
    if like.dtype == torch.float64 and like.device.type == "cpu":  # the arrays themselves (no copy when contiguous)
        to = lambda x: torch.from_numpy(np.ascontiguousarray(x))  # noqa: E731
    else:
        to = lambda x: torch.from_numpy(np.ascontiguousarray(x)).to(like)  # noqa: E731
    return QPResult(to(y), to(mu), torch.from_numpy(status), to(slack), iterations, active)


@lru_cache(maxsize=32)
def _tridiagonal(horizon: int, dt: float, dtau: float, weight: float,
                 anchor: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """LDLᵀ factor (LAPACK ``pttrf``) of each joint's K = I/Δτ² + 2λDᵀD, D the (H − 1) × H
    finite differences over ``dt`` (``eq_joint_ang``) — with ``anchor`` also the first waypoint's
    difference from zero (H × H); cached, read-only."""
    lap = 2.0 * weight / dt**2
    diag = np.full(horizon, 1.0 / dtau**2 + 2.0 * lap)
    diag[[0, -1]] = 1.0 / dtau**2 + lap
    if anchor:
        diag[0] += lap
    if horizon == 1:  # one waypoint: no differences, K = 1/Δτ² (LAPACK wants an off-diagonal)
        diag[0] = 1.0 / dtau**2 + (lap if anchor else 0.0)
        d, e, info = diag, np.zeros(0), 0
    else:
        d, e, info = lapack.dpttrf(diag, np.full(horizon - 1, -lap))
    if info != 0:
        raise ValueError(f"ChunkQP: the smoothing metric is not positive definite (dtau={dtau}, weight={weight})")
    for array in (d, e):  # shared by every solve through the cache: never updated in place
        array.setflags(write=False)
    return d, e


@lru_cache(maxsize=32)
def _pin_reach(d: bytes, e: bytes, pinned: tuple[int, ...]) -> np.ndarray:
    """W G⁻¹ (H, p) of :class:`CutRows`' pinned waypoints, W = K⁻¹E_P, G = E_PᵀW, for the factor (d, e) of
    :func:`_tridiagonal` (as bytes: the cache key); cached, read-only."""
    factor = np.frombuffer(d), np.frombuffer(e)
    unit = np.zeros((1, len(factor[0]), len(pinned)))
    unit[0, list(pinned), np.arange(len(pinned))] = 1.0
    reach = _kinv(factor, unit)[0]
    held = reach @ np.linalg.inv(reach[list(pinned)])
    held.setflags(write=False)
    return held


def _kinv(factor: tuple[np.ndarray, np.ndarray], x: np.ndarray) -> np.ndarray:
    """K⁻¹x for chunks x (B, H, n): one banded solve with the B·n joints as right-hand sides."""
    B, H, n = x.shape
    if H == 1:
        return x / factor[0][0]
    sol, _ = lapack.dpttrs(*factor, x.transpose(1, 0, 2).reshape(H, B * n))
    return sol.reshape(H, B, n).transpose(1, 0, 2)


def _t_norm2(a: np.ndarray, dt: float) -> np.ndarray:
    """‖Tᵀa‖² per sample (B,) for rows a (B, H, n): the row in the velocity coordinates w of
    :meth:`ChunkQP.solve` (first entry Σ_i a_i, then dt Σ_{i ≥ k} a_i), its singularity test."""
    tail = np.cumsum(a[:, ::-1], 1)[:, ::-1]
    return (tail[:, 0] ** 2).sum(1) + dt**2 * (tail[:, 1:] ** 2).sum((1, 2))


@lru_cache(maxsize=32)
def _linear_term(horizon: int, dt: float, dtau: float, smoothing: float, correction: bool,
                 smooth_first: bool) -> np.ndarray:
    """M (H, H) with c = M y0 the linear term of :meth:`ChunkQP.solve` in w (unanchored) per joint: first the
    tail sums Σ_{i ≥ k} y0_i/Δτ² (times dt beyond the first), with the correction smoothing
    2λ(y0_k − y0_{k−1})/dt (and 2λ y0_0/dt² when the first waypoint is smoothed). max |c| scales the
    tolerance of the box-free solve; cached, read-only."""
    idx = np.arange(horizon)
    M = (idx[None, :] >= idx[:, None]).astype(np.float64) / dtau**2
    M[1:] *= dt
    if correction and smoothing > 0:
        k = idx[1:]
        M[k, k] += 2.0 * smoothing / dt
        M[k, k - 1] -= 2.0 * smoothing / dt
        if smooth_first:
            M[0, 0] += 2.0 * smoothing / dt**2
    M.setflags(write=False)
    return M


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


def _initial_active(warm_start: tuple[np.ndarray, np.ndarray, np.ndarray], m: int):
    """The active set (upper, lower bounds (B, n, H), barrier rows (B, m)) to start from: a previous
    solve's (``warm_start``); rows beyond the previous solve's inactive."""
    up, down, last = warm_start
    bar = np.zeros((up.shape[0], m), dtype=bool)
    k = min(m, last.shape[1])
    bar[:, :k] = last[:, :k]
    return up.copy(), down.copy(), bar


def _held_bounds(active: np.ndarray, bound: np.ndarray, rhs: np.ndarray, dt: float, dtau: float, weight: float,
                 anchored: bool, smooth_first: bool) -> np.ndarray:
    """min ½wᵀPw − rhsᵀw per joint (rows) and right-hand side (last axis) with the active w held:
    at ``bound`` for the first right-hand side (c), at 0 for the others (the rows' directions e).

    P = TᵀT/Δτ² + 2λ diag(S) is dense in w, but in the positions u = Tw it is the tridiagonal
    metric of ``eq_fm_cbf_const``. Holding the active velocities fixes each stretch of waypoints
    between two free velocities to move as one block: u_i = t_i + z_{b(i)}, t from the held
    velocities, z_j = Σ_{l ≤ j} s_l w_l the blocks' levels. In z the problem is tridiagonal again —
    diagonal nⱼ/Δτ² + q_j + q_{j+1}, off-diagonal −q_{j+1} (n_j waypoints in block j,
    q_j = 2λS_j/s_j² its velocity's smoothing, s_j its column of T), diagonally dominant — so every
    joint, chained into one system, is a single O(H) banded solve (LAPACK ``ptsv``) in
    place of dense solves as large as the active sets.
    """
    J, H, C = rhs.shape
    free = ~active
    out = np.zeros((J, H, C))
    out[..., 0] = np.where(active, bound, 0.0)
    flat = np.flatnonzero(free)
    if flat.size == 0:
        return out
    joint, k = np.divmod(flat, H)
    step, q_all = _chain_weights(H, dt, weight, anchored, smooth_first)
    t = np.cumsum(out[..., 0] * step, axis=1)
    inside = np.cumsum(free, axis=1) > 0  # waypoints at or after the joint's first free velocity
    block = (np.cumsum(free.ravel()) - 1).reshape(J, H)[inside]
    size = np.bincount(block, minlength=flat.size)
    t_sum = np.bincount(block, weights=t[inside], minlength=flat.size)
    s_k, q = step[k], q_all[k]
    same = joint[1:] == joint[:-1]  # free velocity j + 1 is in velocity j's joint
    q_next = np.where(same, q[1:], 0.0)
    rho = rhs.reshape(J * H, C)[flat] / s_k[:, None]
    b = rho.copy()
    b[:-1] -= np.where(same[:, None], rho[1:], 0.0)
    b[:, 0] -= t_sum / dtau**2
    diag = size / dtau**2 + q
    diag[:-1] += q_next
    z = b / diag[:, None] if flat.size == 1 else lapack.dptsv(diag, -q_next, b, overwrite_d=1, overwrite_b=1)[2]
    z[1:] -= np.where(same[:, None], z[:-1], 0.0)  # the free velocities from the blocks' levels
    out.reshape(J * H, C)[flat] = z / s_k[:, None]
    return out


@lru_cache(maxsize=32)
def _chain_weights(horizon: int, dt: float, weight: float, anchored: bool, smooth_first: bool):
    """T's column scales s (1 for the unanchored w₀, the first position; dt else) and each velocity's
    smoothing weight q = 2λS/s² in the block chain of :func:`_held_bounds`; cached, read-only."""
    step = np.full(horizon, dt)
    step[0] = dt if anchored else 1.0
    smooth = np.ones(horizon)
    smooth[0] = _first_smoothing(anchored, smooth_first, dt)
    q = 2.0 * weight * smooth / step**2
    for array in (step, q):
        array.setflags(write=False)
    return step, q


def _first_smoothing(anchored: bool, smooth_first: bool, dt: float) -> float:
    """S₀, the smoothing weight of w₀: 1 for the first velocity (anchored), 1/dt² for the first
    position (its correction over dt), 0 when the first waypoint is not smoothed."""
    if not smooth_first:
        return 0.0
    return 1.0 if anchored else 1.0 / dt**2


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


def _rows_dual(S: np.ndarray, gap: np.ndarray, singular: np.ndarray, guess: np.ndarray | None = None) -> np.ndarray:
    """ν ≥ 0 minimising ½νᵀSν − gapᵀν per sample (Lawson–Hanson NNLS on S's Cholesky factor).

    ``guess`` (B, m): rows expected active (the previous cut's active rows and the new one). Where
    the guess satisfies the optimality conditions — its multipliers positive, every other row met —
    it is the solution (the dual is strictly convex) and the NNLS is skipped.
    """
    B, m = gap.shape
    mu = np.zeros((B, m))
    for i in range(B):
        mu[i] = _chunk_dual(S[i], gap[i], singular[i], None if guess is None else guess[i])
    return mu


def _chunk_dual(S: np.ndarray, gap: np.ndarray, singular: np.ndarray, guess: np.ndarray | None) -> np.ndarray:
    """:func:`_rows_dual` of one sample (S (m, m), gap, singular and guess (m,)): ν (m,), 0 on singular rows."""
    mu = np.zeros(len(gap))
    keep = ~singular
    if keep.all():
        Si, gi = S, gap
    elif keep.any():
        kept = np.flatnonzero(keep)
        Si, gi = S[kept[:, None], kept], gap[kept]
    else:
        return mu
    trace = float(Si.diagonal().sum())  # the regularisation is relative (S scales with Δτ² and 1/λ); rows that
    Si = Si.copy()  # the held bounds fix: S = 0
    Si.flat[:: len(Si) + 1] += 1e-12 * (trace if trace > 0 else 1.0)
    nu = None if guess is None else _settle_guess(Si, gi, guess[keep])
    if nu is None:
        L = np.linalg.cholesky(Si)
        nu = nnls(L.T, np.linalg.solve(L, gi))[0]
    mu[keep] = nu
    return mu


def _settle_guess(S: np.ndarray, gap: np.ndarray, active: np.ndarray) -> np.ndarray | None:
    """Active-set steps on ½νᵀSν − gapᵀν, ν ≥ 0, from the rows ``active``: solve on the active rows,
    drop the most negative multiplier or add the most violated row, a few times. On reaching the
    optimality conditions (KKT: ν_active > 0 and gap − Sν ≤ 0 on the other rows) return ν; None leaves
    the problem to the NNLS."""
    m = len(gap)
    active = active.copy()
    for _ in range(2 * m):
        rows = np.flatnonzero(active)
        if rows.size == 0:
            return None
        x = _spd_solve(S if rows.size == m else S[rows[:, None], rows], gap if rows.size == m else gap[rows])
        if (x <= 0).any():
            active[rows[np.argmin(x)]] = False
            continue
        if rows.size == m:  # every row active with a positive multiplier: no other row to check
            return x
        nu = np.zeros(m)
        nu[rows] = x
        violation = gap - S @ nu
        violation[rows] = -np.inf
        worst = int(np.argmax(violation))
        if violation[worst] <= 0:
            return nu
        active[worst] = True
    return None


def _spd_solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """A⁻¹b for a small symmetric positive definite A (Cholesky, LAPACK ``posv``; LU where that fails)."""
    if len(b) == 1:
        return b / A[0, 0]
    _, x, info = lapack.dposv(A, b)
    return x if info == 0 else np.linalg.solve(A, b)


def _np(x: torch.Tensor) -> np.ndarray:
    if x.dtype == torch.float64 and x.device.type == "cpu" and not x.requires_grad:
        return x.numpy()  # its memory: read only here
    return x.detach().to("cpu", torch.float64).numpy()
