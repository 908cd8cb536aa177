"""CBF-FM chunks a robot can track: corrections are detours along the path, not single thrown waypoints."""

import torch

from barrierflow.cli.demo import SPHERE_R, simulate
from barrierflow.flow import Sampler
from barrierflow.kinematics import PointKinematics
from barrierflow.plugins import CBFFM, Smoothing, SphereBarrier
from barrierflow.plugins.cbf_fm import _Run


def _steps(chunk: torch.Tensor) -> torch.Tensor:
    return (chunk[:, 1:] - chunk[:, :-1]).norm(dim=-1)


def _second_diff(chunk: torch.Tensor) -> torch.Tensor:
    return (chunk[:, 2:] - 2 * chunk[:, 1:-1] + chunk[:, :-2]).norm(dim=-1)


def test_demo_chunks_keep_the_unfiltered_smoothness_and_are_safe():
    """The demo's concentrated lines cross the sphere near its centre, where a squared-distance
    barrier's linearisation asks for steps ≫ r. Before the correction smoothing, single waypoints
    were thrown 12.6 away (52× the unfiltered largest step, second difference 70×)."""
    torch.set_num_threads(1)
    result = simulate(batch=16, steps=10, seed=0)
    raw, safe = result["unfiltered"]["chunk"], result["cbf_fm"]["chunk"]
    assert (result["unfiltered"]["min_h"] < 0).any()  # the filter has work to do
    assert (result["cbf_fm"]["min_h"] >= 0).all()
    assert _steps(safe).max() <= 1.5 * _steps(raw).max()
    step = _steps(raw).mean()
    assert _second_diff(safe).mean() <= 2 * _second_diff(raw).mean() + step**2 / SPHERE_R


def test_inactive_barrier_leaves_the_policy_chunk_untouched():
    """Smoothing of the correction (the default) costs nothing when no correction is needed; the
    paper's chunk smoothing λ‖Dy‖² low-passes the policy's own motion at every active step."""
    kin = PointKinematics(2)
    far = SphereBarrier([10.0, 10.0], 0.5)
    x1 = torch.stack([torch.linspace(-1, 1, 12), torch.sin(torch.linspace(0, 6, 12))], -1).double()
    flow = lambda z, tau, c: (x1 - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)  # noqa: E731
    z0 = torch.randn(4, 12, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    plain, _ = Sampler(flow, 10).sample(z0=z0.clone())
    chunks = {}
    for of in ("correction", "chunk"):
        cb = CBFFM(far, kin, alpha=5.0, kappa=50.0, tau_s=0.5, condition="discrete",
                   terms=[Smoothing(10.0, 1 / 30, of=of)])
        chunks[of], _ = Sampler(flow, 10, callbacks=[cb]).sample(z0=z0.clone())
    torch.testing.assert_close(chunks["correction"], plain, rtol=0, atol=1e-12)
    assert (chunks["chunk"] - plain).abs().max() > 1e-2


def test_brake_returns_the_fastest_certified_slow_down_towards_holding():
    """Where cuts cannot meet the target, the chunk is scaled towards holding the robot's state:
    the largest scale on the grid whose exact h meets the target (independently recomputed here)."""
    kin = PointKinematics(2)
    sphere = SphereBarrier([1.0, 0.0], 0.5)
    cb = CBFFM(sphere, kin, alpha=5.0, kappa=200.0, tau_s=0.5, condition="discrete")
    run = _Run(first_active=0, box_steps=None, zero=torch.zeros(1, dtype=torch.float64))
    state = torch.zeros(1, 2, dtype=torch.float64)
    y = torch.stack([torch.linspace(0.1, 1.0, 10), torch.zeros(10)], -1).double()[None]  # ends in the sphere
    target = torch.zeros(1, dtype=torch.float64)
    braked, h = cb._brake(run, y, cb.chunk_h(y, kin), target, state, kin, torch.zeros(1, dtype=torch.bool), grid=8)
    scales = [t / 8 for t in range(8, -1, -1)]
    safe = [t for t in scales if float(cb.chunk_h(t * y, kin)) >= 0]
    torch.testing.assert_close(braked, safe[0] * y)
    assert float(h) >= 0 and sphere.value(braked, kin).min() >= 0
    assert int(run.braked) == 1


def test_a_chunk_through_a_spheres_centre_moves_out_by_what_it_needs():
    """Concentrated lines 0.05 and 0.2 from a sphere's centre, the correction smoothed: each chunk's largest
    waypoint move stays within 1.3× the largest distance a flow waypoint lies inside the sphere (what pushing it to
    the surface takes). A cut linearised there, where ∇h = 2(p − c) is small, asks (t − h)/‖∇h‖ ≫ r; the cuts only
    add rows, so before the step's overshoot was pulled back the chunks moved 1.9× that (min h 0.34 instead of
    ~0.01)."""
    H, kin = 24, PointKinematics(2)
    sphere = SphereBarrier([0.0, 2.0], 0.5)
    for offset in (0.05, 0.2):
        line = torch.stack([torch.linspace(-2, 2, H), torch.full((H,), 2.0 + offset)], -1).double()

        def flow(z, tau, condition, line=line):
            return (line - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)

        cb = CBFFM(sphere, kin, alpha=5.0, kappa=200.0, tau_s=0.5, condition="discrete", recovery="finite_time",
                   terms=[Smoothing(100.0, 1 / 30)])
        z0 = line + 0.5 * torch.randn(64, H, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
        z, trace = Sampler(flow, 10, callbacks=[cb]).sample(z0=z0.clone())
        raw, _ = Sampler(flow, 10).sample(z0=z0.clone())
        assert bool(trace.summary["cbf_certified"].all())
        assert (((z - torch.tensor([0.0, 2.0], dtype=z.dtype)) ** 2).sum(-1) >= 0.25 - 1e-9).all()
        need = (0.5 - (raw - torch.tensor([0.0, 2.0], dtype=raw.dtype)).norm(dim=-1)).clamp_min(0).amax(1)
        moved = (z - raw).norm(dim=-1).amax(1)
        assert (moved <= 1.3 * need).all(), (offset, (moved / need).max())
