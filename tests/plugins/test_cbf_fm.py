"""CBF-FM (Algorithm 1) on synthetic flows whose unfiltered samples are unsafe."""

import math
from pathlib import Path

import pytest
import torch

from barrierflow.flow import ActionSpace, Sampler, SamplerCallback
from barrierflow.kinematics import ChainKinematics, PointKinematics
from barrierflow.plugins import CBFFM, Smoothing, SphereBarrier, VelocityBox, WallBarrier

KIN = PointKinematics(2)


def drift_flow(velocity: torch.Tensor):
    """A smooth flow: every waypoint drifts with a constant velocity."""

    def v(z: torch.Tensor, tau: torch.Tensor, condition: object) -> torch.Tensor:
        return velocity.to(z).expand_as(z)

    return v


def sample(cb, velocity, steps, shape=(8, 2), batch=32, seed=0, noise_scale=0.2, **kw):
    gen = torch.Generator().manual_seed(seed)
    z0 = torch.randn(batch, *shape, generator=gen, dtype=torch.float64) * noise_scale
    callbacks = [] if cb is None else [cb]
    return Sampler(velocity, steps, callbacks=callbacks, **kw).sample(z0=z0.clone())


def test_point_mass_through_sphere_is_safe_and_theorem3_holds():
    """A smooth drift carries every chunk into a sphere; the paper's continuous condition
    keeps all samples safe with fine steps, and h(z₁) ≥ (h₀ − Mτ_s)e^{−α(1−τ_s)} holds up to
    the Euler error O(Δτ)."""
    flow = drift_flow(torch.tensor([3.0, 0.0]))
    bar = SphereBarrier([3.0, 0.0], 0.5)
    unsafe, _ = sample(None, flow, 200)
    assert (bar.value(unsafe, KIN).amin(1) < 0).float().mean() > 0.5
    cb = CBFFM(bar, KIN, alpha=5.0, kappa=30.0, tau_s=0.2)
    _z, trace = sample(cb, flow, 200)
    s = trace.summary
    assert (s["min_h_end"] >= 0).all()
    assert (s["h_end"] >= s["theorem3_bound"] - 5e-3).all()
    assert (s["theorem3_bound"] > 0).any()


def test_discrete_cbf_condition_holds_after_each_active_step_up_to_euler_error():
    """Continuous condition, wall on a point mass: per-waypoint h is affine, so the Euler
    step's only error is the soft-min curvature: h(z_{k+1}) ≥ (1 − αΔτ) h(z_k) − (κ/2)
    max_i (n·Δz_i)² (second-order Taylor bound of eq_log_exp)."""
    flow = drift_flow(torch.tensor([0.0, 2.0]))
    bar = WallBarrier([0.0, -1.0], -1.0)  # h = 1 − y
    alpha, kappa = 2.0, 30.0
    records = []

    class Recorder(SamplerCallback):
        def on_step_end(self, ctx):
            if ctx.tau >= 0.3 - 1e-9:
                records.append((ctx.z.clone(), ctx.z_next.clone(), ctx.dtau))

    cb = CBFFM(bar, KIN, alpha=alpha, kappa=kappa, tau_s=0.3)
    z0 = torch.randn(16, 8, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(1)) * 0.1
    Sampler(flow, 10, callbacks=[cb, Recorder()]).sample(z0=z0)
    assert records
    for z, z_next, dtau in records:
        h, h_next = cb.chunk_h(z, KIN), cb.chunk_h(z_next, KIN)
        step = ((z_next - z) * torch.tensor([0.0, -1.0], dtype=z.dtype)).sum(-1)
        bound = (1 - alpha * dtau) * h - 0.5 * kappa * step.pow(2).amax(1)
        assert (h_next >= bound - 1e-12).all()


def test_planar_arm_through_sphere_is_safe():
    kin = ChainKinematics.from_mjcf(Path(__file__).with_name("planar2.xml"), "tip")
    flow = drift_flow(torch.tensor([0.6, 0.0]))  # the shoulder swings the tip into the sphere
    start = kin.position(torch.zeros(1, 1, 2, dtype=torch.float64))[0, 0]
    bar = SphereBarrier([0.9 * math.cos(0.6), 0.9 * math.sin(0.6), 0.0], 0.15, frame="tip")
    assert torch.allclose(start, torch.tensor([0.9, 0.0, 0.0], dtype=torch.float64))
    unsafe, _ = sample(None, flow, 100, shape=(6, 2), noise_scale=0.05, batch=8)
    assert (bar.value(unsafe, kin).amin(1) < 0).all()
    cb = CBFFM(bar, kin, alpha=5.0, kappa=200.0, tau_s=0.0)
    _z, trace = sample(cb, flow, 100, shape=(6, 2), noise_scale=0.05, batch=8)
    assert (trace.summary["min_h_end"] >= 0).all()
    assert (trace.summary["h_end"] >= trace.summary["theorem3_bound"] - 1e-3).all()


def test_velocity_box_holds_and_smoothing_smooths():
    flow = drift_flow(torch.tensor([3.0, 0.0]))
    bar = SphereBarrier([1.5, 0.0], 0.5)
    dt, vmax = 0.1, 4.0
    cb = CBFFM(bar, KIN, alpha=5.0, kappa=100.0, tau_s=0.5, terms=[VelocityBox(-vmax, vmax, dt)])
    z, _trace = sample(cb, flow, 50)
    assert (torch.diff(z, dim=1).abs() / dt <= vmax + 1e-6).all()
    roughness = []
    for weight in (0.0, 1e-3, 1e-2):
        cb = CBFFM(bar, KIN, alpha=5.0, kappa=100.0, tau_s=0.5, terms=[Smoothing(weight, dt)])
        z, _ = sample(cb, flow, 50, noise_scale=1.0)
        roughness.append(float(torch.diff(z, dim=1).pow(2).sum()))
    assert roughness[0] > roughness[1] > roughness[2]


def test_callbacks_compose_in_order():
    seen = []

    class Push(SamplerCallback):
        def __init__(self, amount):
            self.amount = amount

        def on_velocity(self, ctx):
            seen.append((self.amount, float((ctx.v - ctx.v_model).abs().max())))
            return torch.full_like(ctx.v, self.amount)

    flow = drift_flow(torch.tensor([0.0, 0.0]))
    z0 = torch.zeros(1, 3, 2, dtype=torch.float64)
    z, trace = Sampler(flow, 4, callbacks=[Push(1.0), Push(2.0)]).sample(z0=z0)
    assert torch.allclose(z, torch.full_like(z, 3.0))  # (1 + 2) · Σ Δτ
    assert seen[:2] == [(1.0, 0.0), (2.0, 1.0)]  # the second sees the first's correction
    assert torch.allclose(trace.stack("delta_norm")[:, 0], torch.full((4,), 3.0 * math.sqrt(6), dtype=torch.float64))


def test_barrier_acts_in_physical_units_through_the_action_space():
    """Policy space is normalised and padded: the wall must hold in physical units."""
    space = ActionSpace(scale=[0.5, 2.0], shift=[1.0, -1.0], policy_dim=4)
    flow = drift_flow(torch.tensor([0.0, 3.0, 0.5, 0.5]))
    bar = WallBarrier([0.0, -1.0], -2.0)  # physical y ≤ 2
    cb = CBFFM(bar, KIN, alpha=5.0, kappa=100.0, tau_s=0.0, condition="discrete")
    z0 = torch.randn(8, 6, 4, dtype=torch.float64, generator=torch.Generator().manual_seed(0)) * 0.1
    z, _trace = Sampler(flow, 100, callbacks=[cb], action_space=space).sample(z0=z0)
    assert (space.to_physical(z)[..., 1] <= 2.0 + 1e-9).all()
    unfiltered, _ = Sampler(flow, 100, action_space=space).sample(z0=z0)
    assert (space.to_physical(unfiltered)[..., 1] > 2.0).all()
    assert torch.allclose(z[..., 2:], unfiltered[..., 2:])  # padding never touched


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"alpha": 0.0}, "alpha"),
        ({"alpha": -1.0}, "alpha"),
        ({"kappa": 0.0}, "kappa"),
        ({"tau_s": 1.5}, "tau_s"),
        ({"tau_s": -0.1}, "tau_s"),
        ({"condition": "euler"}, "condition"),
        ({"barriers": []}, "barriers"),
    ],
)
def test_bad_parameters_raise(kwargs, match):
    params = {"barriers": WallBarrier([1.0, 0.0], 0.0), "kinematics": KIN, **kwargs}
    with pytest.raises(ValueError, match=match):
        CBFFM(**params)


def test_bad_barriers_and_inputs_raise():
    with pytest.raises(ValueError, match="radius"):
        SphereBarrier([0.0, 0.0], 0.0)
    with pytest.raises(ValueError, match="normal"):
        WallBarrier([0.0, 0.0], 1.0)
    flow = drift_flow(torch.tensor([1.0, 0.0]))
    sampler = Sampler(flow, 5, callbacks=[CBFFM(WallBarrier([1.0, 0.0], -5.0), KIN)])
    bad = torch.zeros(2, 4, 2)
    bad[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="z0"):
        sampler.sample(z0=bad)
    with pytest.raises(ValueError, match="q: expected last dimension"):
        sampler.sample(z0=torch.zeros(2, 4, 3))
    nan_flow = Sampler(lambda z, t, c: z * float("nan"), 3, chunk_shape=(4, 2))
    with pytest.raises(ValueError, match="v:"):
        nan_flow.sample(batch_size=1)
    with pytest.raises(ValueError, match="alpha"):
        Sampler(flow, 5, callbacks=[CBFFM(WallBarrier([1.0, 0.0], 0.0), KIN, alpha=10.0, condition="discrete")]).sample(
            z0=torch.zeros(1, 4, 2)
        )


def test_numeric_parameters_accept_numpy_and_one_element_tensors_but_not_bools():
    """alpha from a config or a tensor (np.float64, torch 0-d) is a number; True is not."""
    import numpy as np

    cb = CBFFM(SphereBarrier([0.0, 0.0], 1.0), KIN, alpha=torch.tensor(2.0), kappa=np.float64(3.0))
    assert (cb.alpha, cb.kappa) == (2.0, 3.0)
    with pytest.raises(ValueError, match="alpha"):
        CBFFM(SphereBarrier([0.0, 0.0], 1.0), KIN, alpha=True)


@pytest.mark.parametrize("condition", ["continuous", "discrete"])
@pytest.mark.parametrize("recovery", ["none", "finite_time"])
def test_filter_does_not_make_chunks_unsafe_that_end_safe_unfiltered(condition, recovery):
    """A drift carries the whole noisy chunk *through* the sphere during denoising and the unfiltered chunks end safe
    beyond it. Bug caught: holding a chunk that is inside the sphere at τ_s to a monotone approach pushes it back
    along ∇h against the drift, and the push outlives the step (3/32 ended unsafe, min h −0.126, before the
    pass-through gate). The chunk must instead be left to the flow, which carries it out: exactly unfiltered."""
    flow = drift_flow(torch.tensor([3.0, 0.0]))
    bar = SphereBarrier([1.5, 0.0], 0.5)
    free, _ = sample(None, flow, 50)
    assert (bar.value(free, KIN).amin(1) >= 0).all()
    cb = CBFFM(bar, KIN, alpha=5.0, kappa=100.0, tau_s=0.5, terms=[VelocityBox(-4.0, 4.0, 0.1)],
               condition=condition, recovery=recovery)
    z, trace = sample(cb, flow, 50)
    assert (trace.summary["h_tau_s"] < 0).sum() > 8  # the trap's precondition: inside the sphere at τ_s
    assert (bar.value(z, KIN).amin(1) >= 0).all()
    assert trace.stack("cbf_passing").any()


def test_overflowing_kappa_and_sphere_are_refused_by_name():
    """κ ≥ 1e300 and a centre at 1e200 crashed deep inside the solver (NaN into scipy); now a clear error."""
    with pytest.raises(ValueError, match="kappa"):
        CBFFM(SphereBarrier([0.0, 0.0], 1.0), KIN, kappa=1e300)
    with pytest.raises(ValueError, match="SphereBarrier"):
        SphereBarrier([1e200, 0.0], 0.5)


def test_recovering_chunk_under_a_from_state_box_is_certified_by_its_cuts():
    """A robot 1 mm from a wall (h = 1 − x, closer than the soft-min's ln(H)/κ = 4.6 mm), noise and a flow that
    push the chunk into the wall while it slides along it, a from-state box and finite-time recovery: the cuts
    certify every waypoint themselves and the chunk slides — nothing is braked. With the box's cap on the
    soft-min of the held state, h(state) − ln(H)/κ < 0, the cuts stopped with waypoints inside and the final
    check braked the chunk towards holding (QArm with its box: frozen at the wall, 0/100 success)."""
    H, n = 10, 2
    state = torch.tensor([[0.999, 0.0]], dtype=torch.float64)
    target = torch.stack([torch.full((H,), 1.02), torch.linspace(0.05, 0.5, H)], -1).to(torch.float64)

    def into_the_wall(z, tau, c):
        return (target - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)

    cb = CBFFM(WallBarrier([-1.0, 0.0], -1.0), KIN, alpha=4.0, kappa=500.0, tau_s=0.5, condition="discrete",
               recovery="finite_time",
               terms=[Smoothing(weight=1.0, dt=0.1), VelocityBox(-2.0, 2.0, dt=0.1, from_state=True)])
    z0 = target + 0.05 * torch.randn(1, H, n, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    chunk, trace = Sampler(into_the_wall, 5, callbacks=[cb]).sample(z0=z0, robot_state=state)
    assert float(cb.waypoint_h(chunk, KIN).min()) >= -1e-9  # every waypoint outside the wall
    assert int(trace.summary["cbf_braked_steps"][0]) == 0
    assert float(chunk[0, -1, 1]) > 0.4  # it slides along the wall as the flow asks (0.5)
    steps = torch.diff(torch.cat([state[:, None], chunk], 1), dim=1)
    assert (steps.abs() <= 0.2 + 1e-9).all()  # and stays in the box
