"""Step-size-aware CBF-FM on concentrated flows (few Euler steps, large final jumps)."""

import pytest
import torch

from barrierflow.flow import Sampler
from barrierflow.kinematics import PointKinematics
from barrierflow.plugins import CBFFM, SphereBarrier, WallBarrier

H = 16
LINE = torch.stack([torch.linspace(-2, 2, H), torch.linspace(1.0, 3.0, H)], -1).double()
KIN = PointKinematics(2)
BARRIERS = {"sphere": SphereBarrier([0.0, 2.0], 0.5), "wall": WallBarrier([0.0, -1.0], -2.5)}


def concentrated(z, tau, condition):
    """v = (x₁ − z)/(1 − τ): every sample lands on LINE, which crosses both barriers."""
    return (LINE - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)


def run(condition, steps, barrier, recovery="finite_time"):
    z0 = torch.randn(32, H, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(steps))
    cb = CBFFM(barrier, KIN, alpha=min(5.0, 0.9 * steps), kappa=200.0, tau_s=0.5,
               condition=condition, recovery=recovery)
    z, trace = Sampler(concentrated, steps, callbacks=[cb]).sample(z0=z0.clone())
    unfiltered, _ = Sampler(concentrated, steps).sample(z0=z0.clone())
    return z, unfiltered, trace


@pytest.mark.parametrize("name", sorted(BARRIERS))
@pytest.mark.parametrize("steps", [5, 10, 20, 50])
def test_discrete_condition_keeps_every_chunk_safe(name, steps):
    barrier = BARRIERS[name]
    z, unfiltered, trace = run("discrete", steps, barrier)
    assert (barrier.value(unfiltered, KIN).amin(1) < 0).all()  # the risk is real
    exact_min = barrier.value(z, KIN).amin(1)
    assert (exact_min >= 0).all()
    assert torch.equal(exact_min, trace.summary["min_h_end"])
    # stays close to the unfiltered chunk: far less than the size of the target
    assert (z - unfiltered).norm(dim=-1).mean() < 0.5


@pytest.mark.parametrize("name", sorted(BARRIERS))
def test_continuous_condition_is_not_enough_at_pi0_step_count(name):
    barrier = BARRIERS[name]
    z, _, _ = run("continuous", 10, barrier)
    assert (barrier.value(z, KIN).amin(1) < 0).any()


def test_discrete_bound_holds_for_chunks_safe_at_tau_s():
    """h(z₁) ≥ (h₀ − Mτ_s)(1 − αΔτ)^K whenever every step met its target."""
    _z, _, trace = run("discrete", 10, BARRIERS["sphere"], recovery="none")
    s = trace.summary
    met = trace.stack("cbf_residual", fill=0).amax(0) <= 1e-8
    assert met.float().mean() > 0.1
    assert (s["h_end"][met] >= s["discrete_bound"][met] - 1e-8).all()


def test_without_recovery_unsafe_noise_only_approaches_the_safe_set():
    _z, _, trace = run("discrete", 10, BARRIERS["sphere"], recovery="none")
    s = trace.summary
    started_unsafe = s["h_tau_s"] < 0
    assert started_unsafe.any()
    # h_{k+1} ≥ (1 − αΔτ) h_k lets a negative h rise towards 0 but not past it
    assert (s["h_end"][started_unsafe] >= s["h_tau_s"][started_unsafe] - 1e-6).all()
