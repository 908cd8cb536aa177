"""The structured QP solver against a reference solver (proxsuite through qpsolvers)."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import qpsolvers
import torch

from barrierflow.plugins.qp import OPTIMAL, RELAXED, SINGULAR, ChunkQP, project_halfspace


def reference(y0, rows_a, rows_b, dtau, dt, lam, vmin=None, vmax=None, start=None, correction=False, anchor=True):
    """eq_fm_cbf_const in δ with a dense D, solved by proxsuite (independent formulation);
    ``correction``: the smoothing λ‖D(y − y0)‖² = λΔτ²‖Dδ‖² of the correction alone, with
    ``anchor`` D's first row δ₀/dt (the correction starts from zero at the current state)."""
    H, n = y0.shape
    N = H * n
    D = np.zeros(((H - 1) * n, N))
    for k in range(H - 1):
        for j in range(n):
            D[k * n + j, k * n + j] = -1 / dt
            D[k * n + j, (k + 1) * n + j] = 1 / dt
    y0f = y0.reshape(-1)
    P = np.eye(N) + 2 * lam * dtau**2 * D.T @ D
    if correction and anchor:  # the correction's first difference from zero (the state) is smoothed too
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


@pytest.mark.parametrize("correction", [False, "anchored", "free"])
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
        qp = ChunkQP(dt=dt, smoothing=lam, vmin=vmin, vmax=vmax, smooth_correction=bool(correction),
                     anchor_correction=correction == "anchored")
        at = torch.tensor(a)[None] if rows > 1 else torch.tensor(a[0])[None]
        bt = torch.tensor(b)[None] if rows > 1 else torch.tensor(b[:1])
        res = qp.solve(torch.tensor(y0)[None], at, bt, dtau, start=None if start is None else torch.tensor(start)[None])
        if int(res.status[0]) == RELAXED:
            continue
        ref = reference(y0, list(a), list(b), dtau, dt, lam, vmin, vmax, start, bool(correction),
                        anchor=correction == "anchored")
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


def _random_rows(rng, B, H, n, m, y0):
    """m cutting-plane-like rows (nearly parallel, like re-linearisations) met at y0 with a margin to go."""
    base = rng.normal(size=(B, 1, H, n))
    a = base + 0.3 * rng.normal(size=(B, m, H, n))
    b = (a * y0[:, None]).sum((2, 3)) + rng.uniform(0.05, 0.5, size=(B, m))
    return a, b


@pytest.mark.parametrize("smoothing", ["none", "correction", "correction_free", "chunk"])
@pytest.mark.parametrize("H", [1, 12, 40])
def test_cut_rows_agree_with_the_dense_solver_and_the_reference_row_by_row(smoothing, H):
    """CutRows (banded y-space solves, rows kept between cuts) against the dense w-space active-set
    solver of the same QP (a box too wide to bind sends ChunkQP there) and against proxsuite, after
    every added row; a zero row (singular, met) and a passing row (0 ≥ −1) ride along."""
    rng = np.random.default_rng(H + 7 * len(smoothing))
    B, n, m, dtau, dt = 3, 3, 6, 0.1, 1 / 30
    lam = {"none": 0.0, "correction": 30.0, "correction_free": 30.0, "chunk": 0.05}[smoothing]
    y0 = np.cumsum(rng.normal(size=(B, H, n)) * 0.02, 1)
    a, b = _random_rows(rng, B, H, n, m, y0)
    a[2, 1], b[2, 1] = 0.0, -1.0  # sample 2: a passing row
    correction = smoothing.startswith("correction")
    kw = dict(dt=dt, smoothing=lam, smooth_correction=correction, anchor_correction=smoothing == "correction")
    qp, dense = ChunkQP(**kw), ChunkQP(**kw, vmin=np.full(n, -1e6), vmax=np.full(n, 1e6))
    y0_t = torch.tensor(y0)
    cuts = qp.rows(y0_t, dtau)
    for r in range(m):
        cuts.add(torch.tensor(a[:, r]), torch.tensor(b[:, r]))
        res = cuts.solve()
        rows_a, rows_b = torch.tensor(a[:, : r + 1]), torch.tensor(b[:, : r + 1])
        ref_dense = dense.solve(y0_t, rows_a[:, 0] if r == 0 else rows_a, rows_b[:, 0] if r == 0 else rows_b, dtau)
        assert res.status.tolist() == ref_dense.status.tolist() == [OPTIMAL] * B
        assert torch.allclose(res.y, ref_dense.y, rtol=0, atol=1e-9), float((res.y - ref_dense.y).abs().max())
        assert torch.allclose(res.mu, ref_dense.mu, rtol=1e-6, atol=1e-6)
        whole = qp.solve(y0_t, rows_a[:, 0] if r == 0 else rows_a, rows_b[:, 0] if r == 0 else rows_b, dtau)
        # ChunkQP.solve without a box is the same computation, all rows at once (its dual from scratch)
        assert torch.allclose(whole.y, res.y, rtol=0, atol=1e-12)
        if r in (0, m - 1):
            for i in range(B):
                ref = reference(y0[i], list(a[i, : r + 1]), list(b[i, : r + 1]), dtau, dt, lam,
                                correction=correction, anchor=smoothing == "correction")
                assert np.abs(res.y[i].numpy() - ref).max() < 1e-6
    # every row met, up to the rows' dual regularisation (1e-12 of S's trace, as in the dense solver)
    assert (torch.einsum("bmhn,bhn->bm", torch.tensor(a), res.y) >= torch.tensor(b) - 1e-8).all()


@pytest.mark.parametrize("B", [1, 3])
@pytest.mark.parametrize("anchored", [False, True])
def test_cut_rows_under_a_box_take_the_box_free_solve_where_no_bound_binds(B, anchored):
    """CutRows with a box (CBF-FM's last denoising step): where the box-free optimum lies in the box it is the
    boxed optimum, taken without the active-set iteration (``iterations`` 1; a cold box path takes >= 2), equal to
    ChunkQP.solve's box path and to proxsuite, row by row; a sample whose bounds bind (a joint 3x faster than the
    box) takes the box path, warm-started from its own last solve, the others stay box-free."""
    rng = np.random.default_rng(3 + B + 10 * anchored)
    H, n, m, dtau, dt, lam, vmax = 10, 3, 4, 0.2, 1 / 30, 30.0, 1.0
    speed = np.full((B, 1, n), 0.1 * vmax * dt)
    fast = B > 1  # sample 0's first joint moves faster than the box allows
    if fast:
        speed[0, 0, 0] = 3.0 * vmax * dt
    y0 = np.cumsum(np.ones((B, H, n)) * speed + rng.normal(size=(B, H, n)) * 0.01 * vmax * dt, 1)
    start = y0[:, 0] - speed[:, 0] if anchored else None
    kw = dict(dt=dt, smoothing=lam, smooth_correction=True, vmin=np.full(n, -vmax), vmax=np.full(n, vmax))
    qp = ChunkQP(**kw)
    y0_t, start_t = torch.tensor(y0), None if start is None else torch.tensor(start)
    base = qp.solve(y0_t, torch.zeros_like(y0_t), torch.full((B,), -1.0, dtype=torch.float64), dtau, start=start_t)
    a, _ = _random_rows(rng, B, H, n, m, y0)  # small cuts from the boxed terms-only chunk: feasible, bounds idle
    b = (a * base.y.numpy()[:, None]).sum((2, 3)) + rng.uniform(0.001, 0.01, size=(B, m))
    cuts = qp.rows(y0_t, dtau, start=start_t)
    for r in range(m):
        cuts.add(torch.tensor(a[:, r]), torch.tensor(b[:, r]))
        res = cuts.solve()
        rows_a, rows_b = torch.tensor(a[:, : r + 1]), torch.tensor(b[:, : r + 1])
        box = qp.solve(y0_t, rows_a[:, 0] if r == 0 else rows_a, rows_b[:, 0] if r == 0 else rows_b, dtau,
                       start=start_t)
        assert res.status.tolist() == box.status.tolist() == [OPTIMAL] * B
        assert torch.allclose(res.y, box.y, rtol=0, atol=1e-9), float((res.y - box.y).abs().max())
        assert torch.allclose(res.mu, box.mu, rtol=1e-6, atol=1e-9)
        held = res.active[0].any((1, 2)) | res.active[1].any((1, 2))
        assert held.tolist() == [fast] + [False] * (B - 1)
        if not fast:
            assert res.iterations == 1
        for i in range(B):
            ref = reference(y0[i], list(a[i, : r + 1]), list(b[i, : r + 1]), dtau, dt, lam, np.full(n, -vmax),
                            np.full(n, vmax), None if start is None else start[i], correction=True)
            assert np.abs(res.y[i].numpy() - ref).max() < 1e-6
    free = qp.rows(y0_t, dtau, start=start_t).terms_only()
    box = qp.solve(y0_t, torch.zeros_like(y0_t), torch.full((B,), -1.0, dtype=torch.float64), dtau, start=start_t)
    assert torch.allclose(free.y, box.y, rtol=0, atol=1e-9)


def test_a_row_the_held_bounds_block_is_not_relaxed_once_they_move():
    """A cold box solve first holds every bound the unconstrained optimum violates: an anchored chunk 3x faster than
    the box has all its velocities held, a row's Schur entry is then ~0 (< 1/rho) and the row was flagged RELAXED for
    the rest of the solve, which ended 9e-5 off proxsuite's optimum of the feasible QP (and OPTIMAL or RELAXED by the
    start and the batch it was solved in). The flag follows the bounds held: OPTIMAL at the reference, cold and warm."""
    B, H, n, m, dtau, dt, lam, vmax = 3, 10, 3, 3, 0.2, 1 / 30, 30.0, 1.0
    rng = np.random.default_rng(3 + B + 10)
    speed = np.full((B, 1, 1), 0.1 * vmax * dt)
    speed[0] = 3.0 * vmax * dt
    y0 = np.cumsum(np.ones((B, H, n)) * speed + rng.normal(size=(B, H, n)) * 0.01 * vmax * dt, 1)
    start = y0[:, 0] - speed[:, 0]
    qp = ChunkQP(dt=dt, smoothing=lam, smooth_correction=True, vmin=np.full(n, -vmax), vmax=np.full(n, vmax))
    y0_t, start_t = torch.tensor(y0[:1]), torch.tensor(start[:1])
    base = qp.solve(torch.tensor(y0), torch.zeros(B, H, n, dtype=torch.float64),
                    torch.full((B,), -1.0, dtype=torch.float64), dtau, start=torch.tensor(start))
    a, _ = _random_rows(rng, B, H, n, m + 1, y0)
    b = (a * base.y.numpy()[:, None]).sum((2, 3)) + rng.uniform(0.001, 0.01, size=(B, m + 1))
    warm = None
    for r in range(m):
        rows_a, rows_b = torch.tensor(a[:1, : r + 1]), torch.tensor(b[:1, : r + 1])
        args = (y0_t, rows_a[:, 0] if r == 0 else rows_a, rows_b[:, 0] if r == 0 else rows_b, dtau)
        ref = reference(y0[0], list(a[0, : r + 1]), list(b[0, : r + 1]), dtau, dt, lam, np.full(n, -vmax),
                        np.full(n, vmax), start[0], correction=True)
        for res in (qp.solve(*args, start=start_t), qp.solve(*args, start=start_t, warm_start=warm)):
            assert res.status.tolist() == [OPTIMAL]
            assert np.abs(res.y[0].numpy() - ref).max() < 1e-9
        warm = res.warm_start()


def test_cut_rows_chunk_smoothing_at_maze_size_matches_the_dense_solve():
    """The Maze2D setting (H = 384, 2 dims, the paper's λ‖Dy‖² with λ = 3000, Δτ = 1/16), with more
    rows than CutRows first stores (10 > 8): banded and dense solves agree."""
    rng = np.random.default_rng(11)
    B, H, n, dtau = 1, 384, 2, 1 / 16
    y0 = np.cumsum(rng.normal(size=(B, H, n)) * 0.05, 1)
    a, b = _random_rows(rng, B, H, n, 10, y0)
    y0_t, a_t, b_t = torch.tensor(y0), torch.tensor(a), torch.tensor(b)
    res = ChunkQP(dt=1.0, smoothing=3000.0).solve(y0_t, a_t, b_t, dtau)
    dense = ChunkQP(dt=1.0, smoothing=3000.0, vmin=np.full(n, -1e6), vmax=np.full(n, 1e6)).solve(y0_t, a_t, b_t, dtau)
    assert res.status.tolist() == dense.status.tolist() == [OPTIMAL]
    assert torch.allclose(res.y, dense.y, rtol=0, atol=1e-8)
    free = ChunkQP(dt=1.0, smoothing=3000.0).rows(y0_t, dtau).terms_only()
    free_dense = ChunkQP(dt=1.0, smoothing=3000.0, vmin=np.full(n, -1e6), vmax=np.full(n, 1e6)).rows(
        y0_t, dtau).terms_only()
    assert torch.allclose(free.y, free_dense.y, rtol=0, atol=1e-8)


def test_cut_rows_flag_singular_and_relaxed_rows_like_the_dense_solver():
    """A violated zero row is SINGULAR; a row stiffer than its slack weight is RELAXED — in both solvers."""
    y0 = torch.zeros(2, 6, 2, dtype=torch.float64)
    a = torch.zeros(2, 6, 2, dtype=torch.float64)
    b = torch.tensor([1.0, -1.0], dtype=torch.float64)
    dense = ChunkQP(dt=0.1, smoothing=0.01, vmin=np.full(2, -1e6), vmax=np.full(2, 1e6))
    for qp in (ChunkQP(dt=0.1, smoothing=0.01), dense):
        res = qp.solve(y0, a, b, 0.1)
        assert res.status.tolist() == [SINGULAR, OPTIMAL] and torch.equal(res.y, y0)
        for i in range(2):  # one chunk at a time (CutRows' batch-1 path)
            res = qp.solve(y0[i:i + 1], a[i:i + 1], b[i:i + 1], 0.1)
            assert res.status.tolist() == [[SINGULAR, OPTIMAL][i]] and torch.equal(res.y, y0[:1])
    stiff = torch.ones(1, 6, 2, dtype=torch.float64)
    for qp in (ChunkQP(dt=0.1, smoothing=1e9, relax_weight=1e3),
               ChunkQP(dt=0.1, smoothing=1e9, relax_weight=1e3, vmin=np.full(2, -1e6), vmax=np.full(2, 1e6))):
        res = qp.solve(y0[:1], stiff, torch.tensor([1.0], dtype=torch.float64), 1e-4)
        assert res.status.tolist() == [RELAXED] and float(res.slack[0]) > 0


def test_rows_that_cycled_under_the_box_now_converge_to_the_exact_solution():
    """Two QArm from-state-box cuts (6 and 8 rows, no bound active) on which the primal-dual row
    updates cycled until the iteration limit and the DAQP fallback: the rows' exact multipliers in
    the anti-cycling phase settle them, at DAQP's solution."""
    data = np.load(Path(__file__).parent / "data" / "qarm_box_cycling_rows.npz")
    for k in range(2):
        dt, lam, rho, correction = data[f"cfg_{k}"]
        qp = ChunkQP(dt=dt, smoothing=lam, vmin=data[f"vmin_{k}"], vmax=data[f"vmax_{k}"], relax_weight=rho,
                     smooth_correction=bool(correction))
        warm = tuple(data[f"warm{j}_{k}"] for j in range(3))
        y0, a, b = (torch.tensor(data[f"{x}_{k}"]) for x in ("y0", "a", "b"))
        res = qp.solve(y0, a, b, float(data[f"dtau_{k}"]), start=torch.tensor(data[f"start_{k}"]), warm_start=warm)
        assert int(res.status[0]) == OPTIMAL and res.iterations < qp.max_iter
        exact = qp.solve(y0, a, b, float(data[f"dtau_{k}"]), start=torch.tensor(data[f"start_{k}"]),
                         warm_start=warm, primal=True)  # the anti-cycling rules from the start
        assert torch.allclose(res.y, exact.y, rtol=0, atol=1e-9)
        daqp = _daqp_solution(qp, y0, a, b, float(data[f"dtau_{k}"]), torch.tensor(data[f"start_{k}"]))
        assert np.abs(res.y[0].numpy() - daqp).max() < 1e-7


def _daqp_solution(qp, y0, a, b, dtau, start):
    """The QP in w solved by ChunkQP's DAQP fallback from scratch, as y (H, n)."""
    from barrierflow.plugins.qp import _structure

    B, H, n = y0.shape
    T, P, _ = _structure(H, qp.dt, dtau, qp.smoothing, True, qp.smooth_first)
    scale = 1.0 / a.flatten(2).norm(dim=-1)
    aj = (a * scale[..., None, None]).numpy().transpose(0, 1, 3, 2)
    offset = start.numpy()[:, :, None]
    y0j = y0.numpy().transpose(0, 2, 1)
    c = (y0j - offset) @ T / dtau**2
    c[..., 1:] += 2.0 * qp.smoothing * np.diff(y0j, axis=-1) / qp.dt
    c[..., 0] += 2.0 * qp.smoothing * (y0j[..., 0] - offset[..., 0]) / qp.dt
    e = aj @ T
    b_w = (b * scale).numpy() - (aj * offset[:, None]).sum((2, 3))
    lo, hi = qp._bounds(n, H, True)
    y, _ = ChunkQP._fallback(np.zeros((B, H, n)), np.zeros(b_w.shape), np.array([True]), P, T, c, e, b_w, lo, hi,
                             offset)
    return y[0]


def test_rows_dual_accepts_a_guess_only_when_it_is_the_optimum():
    """The warm guess of the rows' dual (last cut's active rows plus the new one) gives the NNLS
    solution whether the guess is right, too large or wrong."""
    from barrierflow.plugins.qp import _rows_dual

    rng = np.random.default_rng(5)
    for _ in range(50):
        m = int(rng.integers(2, 9))
        A = rng.normal(size=(1, m, 12)) + rng.normal(size=(1, 1, 12))
        S = A @ A.transpose(0, 2, 1)
        gap = rng.normal(size=(1, m))
        singular = np.zeros((1, m), dtype=bool)
        exact = _rows_dual(S, gap, singular)
        for guess in (exact > 0, np.ones((1, m), dtype=bool), rng.random((1, m)) < 0.5):
            assert np.abs(_rows_dual(S, gap, singular, guess=guess) - exact).max() < 1e-9 * (1 + np.abs(exact).max())


def test_the_rows_dual_imports_nothing_inside_a_solve():
    """The rows' NNLS (taken where no warm guess settles the dual) imports nothing at solve time: a first
    ``import scipy.optimize`` inside a QArm risky chunk's second cut cost that chunk 0.37 s (issue 9: the bench's
    214–330 ms p99). In a fresh interpreter, as the bench and eval run."""
    code = (
        "import sys\n"
        "import numpy as np\n"
        "from barrierflow.plugins.qp import _rows_dual\n"
        "before = set(sys.modules)\n"
        "S = np.array([[[2.0, 1.0], [1.0, 2.0]]])\n"
        "mu = _rows_dual(S, np.array([[1.0, -3.0]]), np.zeros((1, 2), dtype=bool))\n"
        "assert mu[0, 0] > 0 and mu[0, 1] == 0\n"
        "print(sorted(set(sys.modules) - before))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def _dense_held(active, bound, rhs, P):
    """Reference for _held_bounds: per joint, the KKT system of min ½wᵀPw − rhsᵀw with w_A held, dense."""
    J, H, C = rhs.shape
    out = np.zeros((J, H, C))
    for j in range(J):
        A, F = active[j], ~active[j]
        fixed = np.zeros((H, C))
        fixed[A, 0] = bound[j, A]
        out[j] = fixed
        if F.any():
            out[j, F] = np.linalg.solve(P[np.ix_(F, F)], rhs[j, F] - P[np.ix_(F, A)] @ fixed[A])
    return out


def test_held_bounds_chain_solve_equals_the_dense_kkt_solve():
    """The block-tridiagonal solve with active bounds held (all joints in one banded chain) against
    dense solves of the same reduced systems, over drawn horizons, active sets, smoothing and anchoring."""
    from barrierflow.plugins.qp import _held_bounds, _structure

    rng = np.random.default_rng(2)
    for _ in range(200):
        H, J, C = int(rng.integers(1, 40)), int(rng.integers(1, 7)), int(rng.integers(1, 4))
        dt, dtau = float(rng.uniform(0.01, 1.0)), float(rng.uniform(0.05, 0.5))
        lam = float(rng.choice([0.0, rng.uniform(0.0, 100.0)]))
        anchored, smooth_first = bool(rng.integers(2)), bool(rng.integers(2))
        _, P, _ = _structure(H, dt, dtau, lam, anchored, smooth_first)
        active = rng.random((J, H)) < rng.uniform(0.0, 1.0)
        if not anchored:
            active[:, 0] = False  # the first position is never bounded
        bound, rhs = rng.normal(size=(J, H)), rng.normal(size=(J, H, C))
        got = _held_bounds(active, bound, rhs, dt, dtau, lam, anchored, smooth_first)
        ref = _dense_held(active, bound, rhs, P)
        assert np.abs(got - ref).max() < 1e-9 * (1 + np.abs(ref).max())


@pytest.mark.parametrize("anchor", [True, False])
def test_anchored_correction_ramps_up_from_the_state(anchor):
    """One row pushing the last waypoint of one joint by c, a smoothing much stiffer than the
    proximity term: the correction minimises Σ(δ_k − δ_{k−1})² with δ_{H−1} = c — from δ_{−1} = 0
    at the current state the linear ramp δ_k = c(k + 1)/H, without the anchor the constant shift δ_k = c
    (the whole chunk, first waypoint included, moved). Both analytic; box-free and dense paths agree."""
    H, n, dtau, dt, lam, c = 10, 2, 0.2, 1 / 30, 1e4, 0.5
    y0 = torch.zeros(1, H, n, dtype=torch.float64)
    a = torch.zeros(1, H, n, dtype=torch.float64)
    a[0, -1, 0] = 1.0
    b = torch.tensor([c], dtype=torch.float64)
    kw = dict(dt=dt, smoothing=lam, smooth_correction=True, anchor_correction=anchor)
    expected = c * (torch.arange(1, H + 1, dtype=torch.float64) / H if anchor else torch.ones(H, dtype=torch.float64))
    for qp in (ChunkQP(**kw), ChunkQP(**kw, vmin=np.full(n, -1e6), vmax=np.full(n, 1e6))):
        y = qp.solve(y0, a, b, dtau).y[0]
        assert torch.allclose(y[:, 0], expected, atol=1e-3 * c)
        assert y[:, 1].abs().max() < 1e-12  # the other joint is untouched
