"""The post-hoc E2E-CBF filter keeps the next state safe."""

import torch

from barrierflow.kinematics import PointKinematics
from barrierflow.plugins import E2ECBF, FilteredActionQueue, WallBarrier


def test_next_state_is_safe_for_a_wall():
    kin = PointKinematics(2)
    wall = WallBarrier([1.0, 0.0], 0.0)  # h = x
    alpha, dt = 5.0, 0.1  # αΔt ≤ 1
    filt = E2ECBF(wall, kin, alpha=alpha, dt=dt)
    q = torch.rand(64, 2, dtype=torch.float64)  # safe states
    q_desired = q + torch.randn(64, 2, dtype=torch.float64)
    q_safe = filt.filter(q_desired, q)
    h, h_next = wall.value(q[:, None], kin)[:, 0], wall.value(q_safe[:, None], kin)[:, 0]
    assert (h_next >= (1 - alpha * dt) * h - 1e-9).all()
    assert (h_next >= 0).all()
    untouched = wall.value(q_desired[:, None], kin)[:, 0] >= (1 - alpha * dt) * h
    assert torch.allclose(q_safe[untouched], q_desired[untouched])


def test_action_queue_filters_each_popped_action():
    kin = PointKinematics(1)
    queue = FilteredActionQueue(E2ECBF(WallBarrier([-1.0], -1.0), kin, alpha=10.0, dt=0.1))  # x ≤ 1
    queue.extend(torch.linspace(0.5, 3.0, 6).view(6, 1))
    q = torch.tensor([0.5])
    while len(queue):
        q = queue.pop(q)
        assert float(q) <= 1.0 + 1e-9
