"""A sample's CBF-FM chunk does not depend on the other samples of its batch (``barrierflow eval
--batch`` samples several episodes in one call), with the recipes' filter: discrete condition,
smoothing of the correction, no box. The decisions taken for a whole batch (more cuts while any
sample is unmet, the brake) leave every other sample's chunk exactly as it is alone."""

import torch

from barrierflow.flow import Sampler
from barrierflow.kinematics import PointKinematics
from barrierflow.plugins import CBFFM, Smoothing, SphereBarrier

KIN = PointKinematics(2)
B, H = 6, 8


def test_each_sample_is_the_same_alone_and_in_a_batch():
    # concentrated flows of a point robot: some chunks cross the sphere (cuts, brakes), some pass wide of it
    side = torch.linspace(-0.9, 0.9, B, dtype=torch.float64)
    along = torch.linspace(0.5, 2.5, H, dtype=torch.float64).expand(B, H)
    targets = torch.stack([along, side[:, None].expand(B, H)], -1)
    z0 = torch.randn(B, H, 2, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    state = torch.stack([torch.full((B,), 0.45, dtype=torch.float64), side], -1)
    cbf = CBFFM(SphereBarrier([1.5, 0.0], 0.5), KIN, alpha=4.0, kappa=100.0, tau_s=0.3, condition="discrete",
                sqp_iters=1, terms=[Smoothing(1.0, 0.1, of="correction")])  # one cut per step leaves some to the brake

    def sample(rows, callbacks=(cbf,)):
        flow = lambda z, tau, c: (targets[rows] - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)  # noqa: E731
        return Sampler(flow, 5, callbacks=callbacks).sample(z0=z0[rows].clone(), robot_state=state[rows])

    batched, trace = sample(slice(None))
    moved = (batched - sample(slice(None), ())[0]).flatten(1).abs().amax(1) > 1e-6
    assert bool(moved.any()) and bool((~moved).any())  # the batch mixes filtered and untouched chunks
    assert bool((trace.summary["cbf_braked_steps"] > 0).any())
    for i in range(B):
        alone, one = sample(slice(i, i + 1))
        assert torch.equal(alone[0], batched[i]), i
        for key in ("cbf_braked_steps", "cbf_unmet_steps", "cbf_certified", "min_h_end"):
            assert torch.equal(one.summary[key][0], trace.summary[key][i]), (i, key)
