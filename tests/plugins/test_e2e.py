"""The post-hoc E2E-CBF filter (``eq_end2end_filter``): the next state stays safe, and the filtered
action is the minimal change — the Euclidean projection that a reference QP solver (daqp) finds."""

import numpy as np
import qpsolvers
import torch

from barrierflow.kinematics import PointKinematics
from barrierflow.plugins import E2ECBF, FilteredActionQueue, SphereBarrier, WallBarrier

ALPHA, DT = 5.0, 0.1  # αΔt ≤ 1


def reference_filter(q_desired: np.ndarray, q: np.ndarray, h: float, grad: np.ndarray, alpha: float = ALPHA,
                     dt: float = DT) -> np.ndarray:
    """argmin ‖q* − q_d‖² s.t. ∇h(q)·(q* − q)/Δt ≥ −α h(q), solved by daqp (independent of the closed form)."""
    n = len(q)
    G = -grad.reshape(1, n) / dt
    b = np.array([alpha * h - grad @ q / dt])
    return qpsolvers.solve_qp(np.eye(n), -q_desired, G, b, solver="daqp")


def test_next_state_is_safe_and_the_correction_is_the_projection():
    """Fails for a filter that freezes at the current state, over-corrects, or touches safe actions."""
    kin = PointKinematics(2)
    wall = WallBarrier([1.0, 0.0], 0.0)  # h = x
    filt = E2ECBF(wall, kin, alpha=ALPHA, dt=DT)
    g = torch.Generator().manual_seed(0)
    q = torch.rand(64, 2, dtype=torch.float64, generator=g)  # safe states
    q_desired = q + torch.randn(64, 2, dtype=torch.float64, generator=g)
    q_safe = filt.filter(q_desired, q)
    h, h_next = q[:, 0], q_safe[:, 0]
    assert (h_next >= (1 - ALPHA * DT) * h - 1e-9).all()
    assert (h_next >= 0).all()
    untouched = q_desired[:, 0] >= (1 - ALPHA * DT) * h
    assert 10 <= untouched.sum() <= 54  # both cases occur
    assert torch.equal(q_safe[untouched], q_desired[untouched])  # a safe action passes unchanged
    for i in range(64):
        ref = reference_filter(q_desired[i].numpy(), q[i].numpy(), float(h[i]), np.array([1.0, 0.0]))
        np.testing.assert_allclose(q_safe[i].numpy(), ref, atol=1e-9)


def test_a_nonlinear_barrier_is_linearised_at_the_current_state():
    """A sphere h = ‖q − c‖² − r²: the filter projects onto the half-space of ``eq_end2end_filter`` with
    ∇h = 2(q − c) at the current state (fails if linearised at the desired action or the gradient is wrong)."""
    kin = PointKinematics(3)
    center, radius = np.array([0.2, -0.1, 0.3]), 0.25
    filt = E2ECBF(SphereBarrier(center.tolist(), radius), kin, alpha=ALPHA, dt=DT)
    rng = np.random.default_rng(1)
    direction = rng.normal(size=(32, 3))
    q = center + direction / np.linalg.norm(direction, axis=1, keepdims=True) * rng.uniform(0.3, 0.6, (32, 1))
    q_desired = center + rng.normal(size=(32, 3)) * 0.2  # often inside the ball
    q_safe = filt.filter(torch.tensor(q_desired), torch.tensor(q)).numpy()
    moved = 0
    for i in range(32):
        h = float(((q[i] - center) ** 2).sum() - radius**2)
        ref = reference_filter(q_desired[i], q[i], h, 2 * (q[i] - center))
        np.testing.assert_allclose(q_safe[i], ref, atol=1e-9)
        moved += not np.allclose(ref, q_desired[i])
    assert moved >= 5


def test_action_queue_pops_in_order_and_filters_each_against_the_given_state():
    """First in, first out; each popped action is filtered from the state passed to ``pop`` (fails for
    last-in-first-out, for a queue that filters against the previous action, or one that skips filtering)."""
    kin = PointKinematics(1)
    filt = E2ECBF(WallBarrier([-1.0], -1.0), kin, alpha=10.0, dt=0.1)  # h = 1 − x: x ≤ 1
    queue = FilteredActionQueue(filt)
    chunk = torch.tensor([[0.1], [0.4], [0.2], [3.0], [0.9], [2.0]], dtype=torch.float64)
    queue.extend(chunk)
    states = torch.tensor([[0.0], [0.3], [0.5], [0.7], [0.8], [0.95]], dtype=torch.float64)
    popped = [queue.pop(s) for s in states]
    assert len(queue) == 0
    for action, state, got in zip(chunk, states, popped, strict=True):
        # αΔt = 1: the one constraint is x* ≤ 1, a safe action passes unchanged, an unsafe one lands on x = 1
        expected = action if float(action) <= 1.0 else torch.ones(1, dtype=torch.float64)
        torch.testing.assert_close(got, expected, rtol=0, atol=1e-12)
        ref = reference_filter(action.numpy(), state.numpy(), 1.0 - float(state), np.array([-1.0]), alpha=10.0)
        np.testing.assert_allclose(got.numpy(), ref, atol=1e-9)
