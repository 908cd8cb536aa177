"""Property tests of CBF-FM over random flows, barriers and velocity boxes (hypothesis).

Truth is recomputed from the returned chunks with the barriers' own ``value`` (not CBFFM's trace):
the filter never ends unsafe a chunk the unfiltered flow ends safe, and a chunk it certifies is safe.
"""

import pytest
import torch
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from barrierflow.flow import Sampler
from barrierflow.kinematics import PointKinematics
from barrierflow.plugins import CBFFM, Smoothing, SphereBarrier, VelocityBox, WallBarrier

N, H, B = 2, 8, 4
KIN = PointKinematics(N)
DT = 0.1

coord = st.floats(-2.0, 2.0, allow_nan=False)
point = st.tuples(coord, coord)


@st.composite
def barrier_specs(draw):
    if draw(st.booleans()):
        return ("sphere", draw(point), draw(st.floats(0.2, 1.0)))
    angle = draw(st.floats(0.0, 6.28))
    return ("wall", angle, draw(st.floats(-1.5, 0.5)))


def build_barrier(spec):
    kind, a, b = spec
    if kind == "sphere":
        return SphereBarrier(list(a), b)
    return WallBarrier([float(torch.cos(torch.tensor(a))), float(torch.sin(torch.tensor(a)))], b)


flow_specs = st.one_of(
    st.tuples(st.just("concentrated"), point, point),  # to a straight target chunk from a to b
    st.tuples(st.just("drift"), point),  # constant velocity
    st.tuples(st.just("affine"), st.integers(0, 2**16)),  # v = Wz + c, random W, c
)


def build_flow(spec):
    if spec[0] == "concentrated":
        s = torch.linspace(0, 1, H, dtype=torch.float64)[:, None]
        target = torch.tensor(spec[1], dtype=torch.float64) * (1 - s) + torch.tensor(spec[2], dtype=torch.float64) * s
        return lambda z, tau, c: (target - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)
    if spec[0] == "drift":
        vel = torch.tensor(spec[1], dtype=torch.float64) * 2
        return lambda z, tau, c: vel.expand_as(z)
    gen = torch.Generator().manual_seed(spec[1])
    w = torch.randn(N, N, generator=gen, dtype=torch.float64)
    bias = torch.randn(N, generator=gen, dtype=torch.float64) * 2
    return lambda z, tau, c: z @ w.T + bias


setups = st.fixed_dictionaries({
    "barriers": st.lists(barrier_specs(), min_size=1, max_size=2),
    "flow": flow_specs,
    "steps": st.sampled_from([5, 10, 20]),
    "terms": st.sampled_from(["none", "smoothing", "box", "box_from_state", "both_from_state"]),
    "vmax": st.floats(1.0, 20.0),
    "smoothing": st.sampled_from([0.1, 1.0, 30.0]),
    "kappa": st.sampled_from([20.0, 100.0, 1000.0]),
    "tau_s": st.sampled_from([0.0, 0.3, 0.5]),
    "state": st.lists(point, min_size=B, max_size=B),
    "seed": st.integers(0, 2**16),
})


def build(spec):
    bars = [build_barrier(b) for b in spec["barriers"]]
    kind, vmax = spec["terms"], spec["vmax"]
    terms = []
    if kind in ("smoothing", "both_from_state"):
        terms.append(Smoothing(spec["smoothing"], DT))
    if kind not in ("none", "smoothing"):
        terms.append(VelocityBox(-vmax, vmax, DT, from_state=kind.endswith("from_state")))
    state = torch.tensor(spec["state"], dtype=torch.float64) if kind.endswith("from_state") else None
    cb = CBFFM(bars, KIN, alpha=min(5.0, 0.9 * spec["steps"]), kappa=spec["kappa"], tau_s=spec["tau_s"],
               terms=terms, condition="discrete", recovery="finite_time")
    z0 = torch.randn(B, H, N, dtype=torch.float64, generator=torch.Generator().manual_seed(spec["seed"]))
    return bars, build_flow(spec["flow"]), spec["steps"], cb, z0, state


def exact_min_h(bars, z):
    return torch.stack([bar.value(z, KIN) for bar in bars], -1).flatten(1).amin(1)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow], print_blob=True)
@given(setups)
@example({  # found by hypothesis in CI: the flow ends a waypoint at the sphere's centre (∇h = 0), its huge correction
    # rounds differently in policy space: the certificate must be the returned chunk's, not the filter's iterate's
    "barriers": [("sphere", (0.0, 0.0), 0.75)], "flow": ("concentrated", (0.0, 0.0), (1.0, 0.5)), "steps": 5,
    "terms": "none", "vmax": 1.0, "smoothing": 0.1, "kappa": 100.0, "tau_s": 0.0,
    "state": [(0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0)], "seed": 0,
})
@example({  # found by hypothesis: the flow ends beyond the sphere, but the from-state box cannot get there
    "barriers": [("sphere", (0.0, 0.0), 0.5)], "flow": ("concentrated", (0.0, 1.0), (0.0, 1.0)), "steps": 5,
    "terms": "box_from_state", "vmax": 1.0, "smoothing": 0.1, "kappa": 20.0, "tau_s": 0.0,
    "state": [(0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, -1.0)], "seed": 0,
})
def test_filter_never_ends_unsafe_a_chunk_the_unfiltered_flow_ends_safe(spec):
    """Bugs caught: a trap that holds a chunk back inside the zone (issue 14), a box that wins over the barrier
    without braking, a certificate read from the filter's own bookkeeping rather than the chunk it returns."""
    bars, flow, steps, cb, z0, state = build(spec)
    unfiltered, _ = Sampler(flow, steps).sample(z0=z0.clone())
    z, trace = Sampler(flow, steps, callbacks=[cb]).sample(z0=z0.clone(), robot_state=state)
    h_free, h_filtered = exact_min_h(bars, unfiltered), exact_min_h(bars, z)
    if state is not None:  # a safe chunk cannot start from an unsafe state under a from-state box
        safe_state = exact_min_h(bars, state[:, None]) >= 0
        h_free = torch.where(safe_state, h_free, -torch.inf)
    assert (h_filtered[h_free >= 0] >= -1e-9).all(), (h_free, h_filtered)
    certified = trace.summary["cbf_certified"]
    assert (h_filtered[certified] >= -1e-9).all(), (certified, h_filtered)


@pytest.mark.parametrize("steps", [5, 10, 20])
def test_a_waypoint_the_flow_takes_to_a_spheres_centre_ends_on_the_sphere(steps):
    """Bug caught: there ∇h = 2(p − c) is rounding noise (the distance form's √(h + r²) too), and the cuts asked
    moves of (t − h)/‖∇h‖: the waypoint ended safe but 11–300 away, a chunk no robot can follow."""
    sphere = SphereBarrier([0.0, 0.0], 0.75)
    s = torch.linspace(0, 1, H, dtype=torch.float64)[:, None]
    target = torch.tensor([1.0, 0.5], dtype=torch.float64) * s  # its first waypoint at the centre
    flow = lambda z, tau, c: (target - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)  # noqa: E731
    cb = CBFFM(sphere, KIN, alpha=min(5.0, 0.9 * steps), kappa=100.0, tau_s=0.0, condition="discrete",
               recovery="finite_time")
    z0 = torch.randn(B, H, N, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    z, trace = Sampler(flow, steps, callbacks=[cb]).sample(z0=z0.clone())
    distance = z[:, 0].norm(dim=-1)
    assert (distance >= 0.75 - 1e-9).all() and (distance <= 0.76).all(), distance
    assert trace.summary["cbf_certified"].all()
    assert (trace.summary["cbf_singular_steps"] == 0).all()


def test_state_closer_to_the_zone_than_the_soft_min_gap_still_ends_every_waypoint_safe():
    """Bug caught: the from-state target is capped at the soft-min h(hold) = h(state) − ln(H)/κ, negative when
    the state is within ln(H)/κ of the zone; the cuts then met a negative target and returned a chunk whose
    waypoints crossed the wall although holding the (safe) state was possible (1/12 risky QArm chunks)."""
    wall = WallBarrier([0.0, -1.0], -1.0)  # h = 1 − y
    cb = CBFFM(wall, KIN, alpha=5.0, kappa=10.0, tau_s=0.5, condition="discrete", recovery="finite_time",
               terms=[VelocityBox(-2.0, 2.0, DT, from_state=True)])
    state = torch.tensor([[0.0, 0.97]], dtype=torch.float64).expand(B, 2).clone()  # h = 0.03 < ln(8)/10 = 0.21
    target = torch.stack([torch.zeros(H), torch.linspace(1.0, 1.3, H)], -1).double()
    flow = lambda z, tau, c: (target - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)  # noqa: E731
    z0 = torch.randn(B, H, N, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 0.1 + state[:, None]
    unfiltered, _ = Sampler(flow, 10).sample(z0=z0.clone())
    assert (exact_min_h([wall], unfiltered) < 0).all()
    z, trace = Sampler(flow, 10, callbacks=[cb]).sample(z0=z0.clone(), robot_state=state)
    assert (exact_min_h([wall], z) >= 0).all()
    assert trace.summary["cbf_certified"].all()
