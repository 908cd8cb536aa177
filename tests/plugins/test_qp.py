"""The structured QP solver against a reference solver (proxsuite through qpsolvers)."""

import numpy as np
import pytest
import qpsolvers
import torch

from barrierflow.plugins.qp import OPTIMAL, RELAXED, SINGULAR, ChunkQP, project_halfspace


def reference(y0, rows_a, rows_b, dtau, dt, lam, vmin=None, vmax=None, start=None, correction=False):
    """eq_fm_cbf_const in δ with a dense D, solved by proxsuite (independent formulation);
    ``correction``: the smoothing λ‖D(y − y0)‖² = λΔτ²‖Dδ‖² of the correction alone."""
    H, n = y0.shape
    N = H * n
    D = np.zeros(((H - 1) * n, N))
    for k in range(H - 1):
        for j in range(n):
            D[k * n + j, k * n + j] = -1 / dt
            D[k * n + j, (k + 1) * n + j] = 1 / dt
    y0f = y0.reshape(-1)
    P = np.eye(N) + 2 * lam * dtau**2 * D.T @ D
    if correction and start is not None:  # the correction's first velocity from the state is smoothed too
        A0 = np.zeros((n, N))
        A0[:, :n] = np.eye(n) / dt
        P = np.eye(N) + 2 * lam * dtau**2 * np.vstack([A0, D]).T @ np.vstack([A0, D])
    q = np.zeros(N) if correction else 2 * lam * dtau * D.T @ (D @ y0f)
    G = [-a.reshape(1, -1) * dtau for a in rows_a]
    h = [np.array([a.reshape(-1) @ y0f - b]) for a, b in zip(rows_a, rows_b, strict=True)]
    if vmin is not None:
        DD, lo, hi = D, np.tile(vmin, H - 1), np.tile(vmax, H - 1)
        if start is not None:
            A0 = np.zeros((n, N))
            A0[:, :n] = np.eye(n) / dt
            DD = np.vstack([A0, D])
            lo = np.concatenate([vmin + start / dt, lo])
            hi = np.concatenate([vmax + start / dt, hi])
        G += [DD * dtau, -DD * dtau]
        h += [hi - DD @ y0f, -(lo - DD @ y0f)]
    d = qpsolvers.solve_qp(P, q, np.vstack(G), np.concatenate(h), solver="proxqp", eps_abs=1e-12, eps_rel=0)
    return (y0f + d * dtau).reshape(H, n)


@pytest.mark.parametrize("correction", [False, True])
@pytest.mark.parametrize("anchored", [False, True])
@pytest.mark.parametrize("rows", [1, 3])
def test_agrees_with_reference_solver(anchored, rows, correction):
    """Optimal cases equal proxsuite's solution; at least 5 of the 6 must be compared (fails if the
    solver flags feasible problems RELAXED and the comparison is silently skipped)."""
    rng = np.random.default_rng(1 + rows + 10 * anchored)
    H, n, dtau, dt = 50, 6, 0.1, 1 / 30
    worst, compared = 0.0, 0
    for _ in range(6):
        y0 = np.cumsum(rng.normal(size=(H, n)) * 0.02, 0)
        start = y0[0] - rng.normal(size=n) * 0.01 if anchored else None
        a = rng.normal(size=(rows, H, n))
        b = (a * y0).sum((1, 2)) + rng.uniform(0.1, 1.0, size=rows)
        lam = float(rng.uniform(0, 0.01)) * (100 if correction else 1)
        vmin, vmax = -np.full(n, 0.6), np.full(n, 0.6)
        qp = ChunkQP(dt=dt, smoothing=lam, vmin=vmin, vmax=vmax, smooth_correction=correction)
        at = torch.tensor(a)[None] if rows > 1 else torch.tensor(a[0])[None]
        bt = torch.tensor(b)[None] if rows > 1 else torch.tensor(b[:1])
        res = qp.solve(torch.tensor(y0)[None], at, bt, dtau, start=None if start is None else torch.tensor(start)[None])
        if int(res.status[0]) == RELAXED:
            continue
        ref = reference(y0, list(a), list(b), dtau, dt, lam, vmin, vmax, start, correction)
        worst = max(worst, float(np.abs(res.y[0].numpy() - ref).max()))
        compared += 1
    assert compared >= 5
    assert worst < 1e-6


def test_smoothing_only_agrees_with_reference():
    rng = np.random.default_rng(7)
    y0 = np.cumsum(rng.normal(size=(20, 3)) * 0.05, 0)
    a = rng.normal(size=(20, 3))
    b = float((a * y0).sum() + 0.5)
    qp = ChunkQP(dt=0.05, smoothing=0.003)
    res = qp.solve(torch.tensor(y0)[None], torch.tensor(a)[None], torch.tensor([b]), 0.2)
    ref = reference(y0, [a], [b], 0.2, 0.05, 0.003)
    assert np.abs(res.y[0].numpy() - ref).max() < 1e-6


def test_closed_form_is_the_qp_optimum_and_satisfies_kkt():
    rng = np.random.default_rng(3)
    y0 = torch.tensor(rng.normal(size=(4, 10, 2)))
    a = torch.tensor(rng.normal(size=(4, 10, 2)))
    b = (a * y0).sum((1, 2)) + torch.tensor([1.0, -1.0, 0.5, 2.0])
    res = project_halfspace(y0, a, b)
    for i in range(4):
        ref = reference(y0[i].numpy(), [a[i].numpy()], [float(b[i])], 1.0, 1.0, 0.0)
        assert np.abs(res.y[i].numpy() - ref).max() < 1e-6
    # KKT: y − y0 = μ a, μ ≥ 0, aᵀy ≥ b, μ (aᵀy − b) = 0
    slack = (a * res.y).sum((1, 2)) - b
    assert (res.mu >= 0).all() and (slack >= -1e-9).all()
    assert torch.allclose(res.y - y0, res.mu.view(-1, 1, 1) * a)
    assert (res.mu * slack).abs().max() < 1e-9
    assert res.mu[1] == 0  # inactive constraint: the flow is left unchanged


def test_infeasible_box_relaxes_without_nan():
    H, n = 10, 2
    y0 = torch.zeros(1, H, n, dtype=torch.float64)
    a = torch.ones(1, H, n, dtype=torch.float64)
    b = torch.tensor([100.0], dtype=torch.float64)  # needs a far move; the box allows 0.1/step
    qp = ChunkQP(dt=0.1, vmin=np.full(n, -1.0), vmax=np.full(n, 1.0))
    res = qp.solve(y0, a, b, 0.1, start=torch.zeros(1, n, dtype=torch.float64))
    assert int(res.status[0]) == RELAXED
    assert torch.isfinite(res.y).all() and float(res.slack[0]) > 0
    vel = torch.diff(torch.cat([torch.zeros(1, 1, n, dtype=torch.float64), res.y], 1), dim=1) / 0.1
    assert vel.abs().max() <= 1.0 + 1e-9  # the box still holds


def test_singular_gradient_is_flagged():
    y0 = torch.zeros(2, 5, 2, dtype=torch.float64)
    a = torch.zeros(2, 5, 2, dtype=torch.float64)
    res = project_halfspace(y0, a, torch.tensor([1.0, -1.0], dtype=torch.float64))
    assert res.status.tolist() == [SINGULAR, OPTIMAL]
    assert torch.isfinite(res.y).all()
