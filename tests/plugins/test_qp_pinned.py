"""Pinned waypoints in the box-free cut QP (``CutRows``) against DAQP with explicit equality constraints."""

import numpy as np
import pytest
import qpsolvers
import torch

from barrierflow.plugins.qp import OPTIMAL, SINGULAR, ChunkQP


def reference(y0, rows_a, rows_b, dtau, lam, pinned):
    """min ‖y − y0‖²/(2Δτ²) + λ‖Dy‖² s.t. aᵀy ≥ b and y_p = y0_p for p in ``pinned``, dense (DAQP)."""
    H, n = y0.shape
    D = np.diff(np.eye(H), axis=0)
    P = np.kron(np.eye(H) / dtau**2 + 2 * lam * D.T @ D, np.eye(n))  # y flattened waypoint-major
    q = -y0.reshape(-1) / dtau**2
    G = -np.stack([a.reshape(-1) for a in rows_a])
    h = -np.asarray(rows_b)
    pins = sorted({p % H for p in pinned})
    A = np.zeros((len(pins) * n, H * n))
    for k, p in enumerate(pins):
        A[k * n:(k + 1) * n, p * n:(p + 1) * n] = np.eye(n)
    b = y0[pins].reshape(-1)
    sol = qpsolvers.solve_qp(P, q, G, h, A if pins else None, b if pins else None, solver="daqp")
    return sol.reshape(H, n)


@pytest.mark.parametrize("lam", [0.0, 3.0])
@pytest.mark.parametrize("pinned", [(0, -1), (4,), ()])
def test_pinned_rows_match_a_dense_solve_with_equality_constraints(lam, pinned):
    """Two active rows, with and without the chunk smoothing: the solution equals the dense QP whose pinned
    waypoints are equality constraints, and the pinned waypoints are y0's exactly (the rows' parts on them
    are constants). Fails if the pins only move y_free, are ignored by the rows, or drop the pins' pull."""
    rng = np.random.default_rng(0)
    B, H, n, dtau = 3, 12, 2, 0.1
    y0 = torch.tensor(rng.normal(size=(B, H, n)))
    rows_a = [torch.tensor(rng.normal(size=(B, H, n))) for _ in range(2)]
    rows_b = [(a * y0).flatten(1).sum(1) + 1.0 for a in rows_a]
    given = [a.clone() for a in rows_a]
    cuts = ChunkQP(dt=1.0, smoothing=lam).rows(y0, dtau, pinned=pinned)
    for a, b in zip(rows_a, rows_b, strict=True):
        cuts.add(a, b)
    result = cuts.solve()
    assert (result.status == OPTIMAL).all()
    for i in range(B):
        expected = reference(y0[i].numpy(), [a[i].numpy() for a in rows_a], [b[i].item() for b in rows_b],
                             dtau, lam, pinned)
        np.testing.assert_allclose(result.y[i].numpy(), expected, rtol=0, atol=1e-9)
    if pinned:
        assert torch.equal(result.y[:, list(pinned)], y0[:, list(pinned)])
    assert all(torch.equal(a, g) for a, g in zip(rows_a, given, strict=True))  # the caller's rows are kept


def test_a_row_only_on_pinned_waypoints_is_singular_and_a_box_is_refused():
    """A row that sees only pinned waypoints cannot be met by moving the others: SINGULAR, y untouched;
    pinned waypoints with a velocity box are refused by name."""
    y0 = torch.zeros(1, 6, 2, dtype=torch.float64)
    a = torch.zeros_like(y0)
    a[0, -1, 0] = 1.0
    cuts = ChunkQP(dt=1.0, smoothing=1.0).rows(y0, 0.1, pinned=(0, -1))
    cuts.add(a, torch.ones(1, dtype=torch.float64))
    result = cuts.solve()
    assert result.status.tolist() == [SINGULAR]
    torch.testing.assert_close(result.y, y0)
    with pytest.raises(ValueError, match="pinned"):
        ChunkQP(dt=1.0, vmin=-torch.ones(2), vmax=torch.ones(2)).rows(y0, 0.1, pinned=(0,))


def test_cbf_fm_refuses_pinned_waypoints_it_cannot_hold():
    """Pinned waypoints are indices, and only the discrete condition's box-free QP holds them."""
    from barrierflow.kinematics import PointKinematics
    from barrierflow.plugins import CBFFM, SphereBarrier
    from barrierflow.plugins.terms import VelocityBox

    sphere, kin = SphereBarrier([0.0, 0.0], 0.5), PointKinematics(2)
    with pytest.raises(ValueError, match="pinned"):
        CBFFM(sphere, kin, condition="discrete", pinned=[0.5])
    with pytest.raises(ValueError, match="pinned"):
        CBFFM(sphere, kin, condition="continuous", pinned=[0, -1])
    with pytest.raises(ValueError, match="pinned"):
        CBFFM(sphere, kin, condition="discrete", pinned=[0], terms=[VelocityBox(vmin=-1.0, vmax=1.0, dt=0.1)])
