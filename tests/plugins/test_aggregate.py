"""Theorem 1 bounds and eq_log_exp_deriv for the chunk soft-min."""

import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from barrierflow.kinematics import PointKinematics
from barrierflow.plugins import SphereBarrier, WallBarrier, chunk_barrier


@settings(max_examples=60, deadline=None)
@given(
    h=st.lists(st.floats(-50, 50, allow_nan=False), min_size=1, max_size=40),
    kappa=st.floats(0.1, 500),
)
def test_theorem1_bounds(h, kappa):
    values = torch.tensor(h, dtype=torch.float64).view(1, -1, 1)
    grad = torch.zeros(1, values.shape[1], 1, 2, dtype=torch.float64)
    h_chunk, _ = chunk_barrier(values, grad, kappa)
    low = min(h) - math.log(len(h)) / kappa
    assert low - 1e-9 <= float(h_chunk) <= min(h) + 1e-9


def test_gradient_matches_autograd_of_eq_log_exp():
    torch.manual_seed(0)
    kin = PointKinematics(3)
    bars = [SphereBarrier([0.1, 0.2, 0.3], 0.4), WallBarrier([0.0, 0.0, 1.0], -0.2)]
    q = torch.randn(2, 7, 3, dtype=torch.float64, requires_grad=True)
    hs = torch.stack([b.value(q, kin) for b in bars], -1)
    h_auto = -torch.logsumexp(-20.0 * hs.flatten(1), 1) / 20.0
    (g_auto,) = torch.autograd.grad(h_auto.sum(), q)
    with torch.no_grad():
        evals = [b.evaluate(q, kin) for b in bars]
        h, g = chunk_barrier(torch.stack([e[0] for e in evals], -1), torch.stack([e[1] for e in evals], -2), 20.0)
    torch.testing.assert_close(h, h_auto.detach(), atol=1e-12, rtol=0)
    torch.testing.assert_close(g, g_auto, atol=1e-10, rtol=0)


def test_moving_obstacle_per_waypoint_centre():
    kin = PointKinematics(2)
    centres = torch.stack([torch.linspace(0, 1, 5), torch.zeros(5)], -1)
    bar = SphereBarrier(centres, 0.5)
    q = centres.unsqueeze(0).clone()
    assert torch.allclose(bar.value(q, kin), torch.full((1, 5), -0.25, dtype=q.dtype))


def test_barrier_values_alone_equal_the_values_with_gradients():
    """``value`` (no gradient: ``h_value``) and ``evaluate`` give bit-identical h, so the cutting-plane
    loop compares the same numbers whichever it evaluated; on identity kinematics ∇_q h = ∂h/∂p."""
    from barrierflow.kinematics import PointKinematics
    from barrierflow.plugins.barriers.superellipse import SuperellipseBarrier

    kin = PointKinematics(2)
    q = torch.randn(3, 7, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 2
    for bar in (SphereBarrier([0.5, 0.2], 0.7), WallBarrier([1.0, -2.0], 0.3), SuperellipseBarrier([0.1, 0.4], 4, 0.8)):
        h, grad = bar.evaluate(q, kin)
        assert torch.equal(bar.value(q, kin), h)
        assert torch.equal(grad, bar.h_task(q)[1])


def test_barriers_fused_equal_barrier_by_barrier():
    """:class:`Barriers` fuses centred barriers (spheres, superellipses) on a point robot into one subtraction and
    one sum: bit-identical to evaluating them one by one, batched or not; a wall or a moving centre falls back."""
    from barrierflow.plugins.barriers.base import Barriers
    from barrierflow.plugins.barriers.superellipse import SuperellipseBarrier

    kin = PointKinematics(2)
    q = torch.randn(3, 7, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 2
    moving = torch.stack([torch.linspace(0, 1, 7), torch.zeros(7)], -1)
    sets = ([SphereBarrier([0.5, 0.2], 0.7), SuperellipseBarrier([0.1, 0.4], 4, 0.8), SuperellipseBarrier([1, 0], 2)],
            [SphereBarrier([0.5, 0.2], 0.7), WallBarrier([1.0, -2.0], 0.3)], [SphereBarrier(moving, 0.5)])
    for barriers in sets:
        fused = Barriers(barriers)
        for chunk in (q, q[:1]):
            hs, gs = fused.evaluate(chunk, kin)
            assert torch.equal(hs, torch.stack([bar.value(chunk, kin) for bar in barriers], 1))
            assert torch.equal(gs, torch.stack([bar.evaluate(chunk, kin)[1] for bar in barriers], 1))
            assert torch.equal(fused.values(chunk, kin), hs)
        assert (fused._kept is not None) == (barriers is sets[0])  # fused where every barrier is centred
