"""Safety callbacks on LeRobot policies act in physical units (unnormalised, unpadded)."""

from __future__ import annotations

import pytest
import torch
from lerobot_test_data import ACTION_DIM, KINDS

from barrierflow.flow import SamplerCallback, StepContext

JOINT = (
    1  # the joint with std 20 and mean -20 in lerobot_test_data's stats: a non-trivial affine map
)


class JointLimit(SamplerCallback):
    """Project each Euler iterate onto ``q[JOINT] <= limit`` in physical units (chain rule back)."""

    def __init__(self, limit: float) -> None:
        self.limit = limit

    def on_velocity(self, ctx: StepContext) -> torch.Tensor:
        y = ctx.action_space.to_physical(ctx.z + ctx.v * ctx.dtau)
        dq = torch.zeros_like(y)
        dq[..., JOINT] = -torch.relu(y[..., JOINT] - self.limit) / ctx.dtau
        return ctx.action_space.velocity_from_physical(dq)


def _limit_and_noise(adapter, observation):
    noise = torch.randn(2, *adapter.chunk_shape, generator=torch.Generator().manual_seed(2))
    free, _ = adapter.sample(observation, noise=noise.clone())
    return float(free[..., JOINT].median()), free, noise


@pytest.mark.parametrize("kind", KINDS)
def test_physical_joint_limit_holds_in_lerobot_units(kind, adapters, observation):
    adapter = adapters[kind]
    limit, free, noise = _limit_and_noise(adapter, observation)
    assert (free[..., JOINT] > limit + 1.0).any()  # unfiltered, the limit is violated
    z, _ = adapter.sampler([JointLimit(limit)]).sample(observation=observation, z0=noise.clone())
    lerobot_units = adapter.postprocessor(z[..., :ACTION_DIM].clone())  # LeRobot's unnormaliser
    assert lerobot_units[..., JOINT].max() <= limit + 1e-3
    assert (lerobot_units[..., JOINT] - free[..., JOINT]).abs().max() > 1.0
    # the filter really moved the constrained joint
    assert (lerobot_units[..., JOINT] - free[..., JOINT]).abs().max() > 1.0


def test_cbffm_wall_in_physical_units(adapters, observation):
    """CBF-FM's wall, given in LeRobot's physical units, holds after LeRobot's own unnormaliser and moved
    the joint (fails if the barrier is evaluated on normalised or padded actions; no skip: a missing
    export fails the import)."""
    from barrierflow import plugins
    from barrierflow.kinematics import PointKinematics

    adapter = adapters["pi0"]
    limit, free, noise = _limit_and_noise(adapter, observation)
    assert (free[..., JOINT] > limit + 1.0).any()
    normal = [0.0] * ACTION_DIM
    normal[JOINT] = -1.0  # h = limit - q[JOINT]
    cbf = plugins.CBFFM(
        plugins.WallBarrier(normal, offset=-limit),
        PointKinematics(ACTION_DIM),
        alpha=5.0,
        tau_s=0.0,
        condition="discrete",
        recovery="finite_time",
        margin=0.5,
    )
    z, _ = adapter.sampler([cbf]).sample(observation=observation, z0=noise.clone())
    lerobot_units = adapter.postprocessor(z[..., :ACTION_DIM].clone())  # LeRobot's unnormaliser
    assert lerobot_units[..., JOINT].max() <= limit + 1e-3
    assert (lerobot_units[..., JOINT] - free[..., JOINT]).abs().max() > 1.0
