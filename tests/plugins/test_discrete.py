"""Step-size-aware CBF-FM on concentrated flows (few Euler steps, large final jumps).

Barrier values, their gradients and the per-step conditions are recomputed here from the
iterates themselves (``ITERATES`` records z_k at every step), not read from CBFFM's trace.
"""

import pytest
import torch

from barrierflow.flow import Sampler, SamplerCallback
from barrierflow.kinematics import PointKinematics
from barrierflow.plugins import CBFFM, SphereBarrier, WallBarrier
from barrierflow.plugins.qp import OPTIMAL

H = 16
LINE = torch.stack([torch.linspace(-2, 2, H), torch.linspace(1.0, 3.0, H)], -1).double()
KIN = PointKinematics(2)
KAPPA, TAU_S = 200.0, 0.5
BARRIERS = {"sphere": SphereBarrier([0.0, 2.0], 0.5), "wall": WallBarrier([0.0, -1.0], -2.5)}


def waypoint_h(z: torch.Tensor, name: str) -> torch.Tensor:
    """The barriers written out by hand: ‖p − (0, 2)‖² − 0.5², and 2.5 − y."""
    if name == "sphere":
        return ((z - torch.tensor([0.0, 2.0], dtype=z.dtype)) ** 2).sum(-1) - 0.25
    return 2.5 - z[..., 1]


def chunk_h(z: torch.Tensor, name: str) -> torch.Tensor:
    """eq_log_exp by hand: −(1/κ) ln Σ_i exp(−κ h_i)."""
    return -torch.logsumexp(-KAPPA * waypoint_h(z, name), 1) / KAPPA


class Iterates(SamplerCallback):
    """Records every Euler iterate z_k (before the step); with the final chunk, z_0 … z_K."""

    def __init__(self) -> None:
        self.z: list[torch.Tensor] = []

    def on_velocity(self, ctx):
        self.z.append(ctx.z.clone())


def concentrated(z, tau, condition):
    """v = (x₁ − z)/(1 − τ): every sample lands on LINE, which crosses both barriers."""
    return (LINE - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)


def run(condition, steps, barrier, recovery="finite_time"):
    """(filtered chunk, unfiltered chunk, trace, iterates z_0 … z_K, alpha)."""
    z0 = torch.randn(32, H, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(steps))
    alpha = min(5.0, 0.9 * steps)
    cb = CBFFM(barrier, KIN, alpha=alpha, kappa=KAPPA, tau_s=TAU_S, condition=condition, recovery=recovery)
    rec = Iterates()
    z, trace = Sampler(concentrated, steps, callbacks=[rec, cb]).sample(z0=z0.clone())
    unfiltered, _ = Sampler(concentrated, steps).sample(z0=z0.clone())
    return z, unfiltered, trace, [*rec.z, z], alpha


@pytest.mark.parametrize("name", sorted(BARRIERS))
@pytest.mark.parametrize("steps", [5, 10, 20, 50])
def test_discrete_condition_keeps_every_chunk_safe(name, steps):
    """Every chunk ends safe (recomputed h) and stays close to the unfiltered one: each chunk's mean
    waypoint displacement ≤ 0.2 (today ≤ 0.15; fails for a filter that over-corrects, e.g. twice the
    minimal correction, or pushes whole chunks away instead of the offending waypoints)."""
    barrier = BARRIERS[name]
    z, unfiltered, trace, _, _ = run("discrete", steps, barrier)
    assert (waypoint_h(unfiltered, name).amin(1) < 0).all()  # the risk is real
    exact_min = waypoint_h(z, name).amin(1)
    assert (exact_min >= 0).all()
    torch.testing.assert_close(exact_min, trace.summary["min_h_end"], rtol=0, atol=1e-12)
    displacement = (z - unfiltered).norm(dim=-1).mean(1)
    assert displacement.max() <= 0.2


@pytest.mark.parametrize("name", sorted(BARRIERS))
def test_continuous_condition_is_not_enough_at_pi0_step_count(name):
    """At 10 steps the continuous condition (``eq_fm_cbf``) is met at every active step — the corrected
    velocity is exactly the closed-form projection (``eq_qp_sol``) of the flow's onto
    ∂h/∂z·v ≥ rate — and it moves the chunks and raises h, yet some chunks end unsafe.
    Fails if the continuous condition does nothing, over- or under-corrects, or uses the wrong rate."""
    z, unfiltered, _, zs, alpha = run("continuous", 10, BARRIERS[name])
    dtau = 0.1
    for k in range(int(TAU_S / dtau), 10):
        zk = zs[k].clone().requires_grad_(True)
        h = chunk_h(zk, name)
        (grad,) = torch.autograd.grad(h.sum(), zk)
        h = h.detach()
        # the paper's rate −αh; recovery="finite_time" (margin 0) raises it to −h/(1 − τ) where h < 0
        rate = torch.where(h < 0, torch.maximum(-alpha * h, -h / max(1 - k * dtau, dtau)), -alpha * h)
        v_flow = concentrated(zs[k], torch.full((32,), k * dtau, dtype=torch.float64), None)
        gap = torch.relu(rate - (grad * v_flow).flatten(1).sum(1))
        projected = v_flow + (gap / grad.flatten(1).pow(2).sum(1)).view(-1, 1, 1) * grad
        v_taken = (zs[k + 1] - zs[k]) / dtau
        torch.testing.assert_close(v_taken, projected, rtol=1e-9, atol=1e-9)
        assert ((grad * v_taken).flatten(1).sum(1) >= rate - 1e-9).all()
    assert (z - unfiltered).norm(dim=-1).mean() > 0.01  # it did correct the chunks
    assert chunk_h(z, name).mean() > chunk_h(unfiltered, name).mean() + 1e-3  # and raised h
    assert (waypoint_h(z, name).amin(1) < 0).any()  # but not enough: the O(Δτ²) Euler error


def test_discrete_bound_holds_for_chunks_safe_at_tau_s():
    """Recomputed from the iterates: h(z_{k+1}) ≥ (1 − αΔτ) h(z_k) at every active step up to the
    reported linearisation residual (≤ 1e-4), so a chunk safe at τ_s ends ≥ h(z_{τ_s})(1 − αΔτ)^K ≥ 0;
    the trace's h_tau_s, h_end, cbf_residual and Theorem-3-style bound agree with the recomputation.
    Fails for a wrong decay factor in the step target (e.g. 1 − α instead of 1 − αΔτ) or a misreported trace."""
    _z, _, trace, zs, alpha = run("discrete", 10, BARRIERS["sphere"], recovery="none")
    dtau, k_s = 0.1, 5
    hs = torch.stack([chunk_h(z, "sphere") for z in zs])  # (K + 1, B)
    targets = (1 - alpha * dtau) * hs[k_s:-1]
    residual = torch.relu(targets - hs[k_s + 1:])
    assert residual.max() <= 1e-4
    assert (residual.amax(0) <= 1e-8).float().mean() > 0.5  # most chunks meet every step exactly
    torch.testing.assert_close(trace.stack("cbf_residual", fill=0)[k_s:], residual, rtol=0, atol=1e-10)
    s = trace.summary
    torch.testing.assert_close(s["h_tau_s"], hs[k_s], rtol=0, atol=1e-12)
    torch.testing.assert_close(s["h_end"], hs[-1], rtol=0, atol=1e-12)
    safe = hs[k_s] >= 0
    assert safe.sum() >= 5
    bound = hs[k_s] * (1 - alpha * dtau) ** (10 - k_s)
    assert (hs[-1][safe] >= bound[safe] - 1e-4).all() and (hs[-1][safe] >= 0).all()
    assert (s["discrete_bound"] <= bound + 1e-12).all()  # h₀ − Mτ_s ≤ h(z_{τ_s}) by the definition of M


@pytest.mark.parametrize("recovery", ["none", "finite_time"])
def test_without_recovery_unsafe_noise_only_approaches_the_safe_set(recovery):
    """A wall on one waypoint makes h affine in z, so each discrete step is exact:
    h_{k+1} = max(h(z_k + vΔτ), (1 − αΔτ) h_k). Without recovery a chunk unsafe at τ_s whose flow keeps
    heading into the wall rises towards 0 by that recursion (up to the cuts' 1e-7 lift) but never past it; with
    ``recovery="finite_time"`` the same chunks end at the margin. Fails if recovery runs anyway, or never."""
    target, alpha, steps = torch.tensor([[0.0, 1.0]], dtype=torch.float64), 5.0, 10  # h(target) = −0.5

    def flow(z, tau, condition):
        return (target - z) / (1 - tau.view(-1, 1, 1))

    wall = WallBarrier([0.0, -1.0], -0.5)  # h = 0.5 − y
    z0 = torch.randn(64, 1, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(3))
    cb = CBFFM(wall, KIN, alpha=alpha, tau_s=TAU_S, condition="discrete", recovery=recovery)
    rec = Iterates()
    z, _ = Sampler(flow, steps, callbacks=[rec, cb]).sample(z0=z0)
    h_tau_s, h_end = 0.5 - rec.z[5][:, 0, 1], 0.5 - z[:, 0, 1]
    started_unsafe = h_tau_s < 0
    assert started_unsafe.sum() >= 10
    if recovery == "finite_time":
        assert (h_end >= -1e-9).all()
        return
    expected, dtau = h_tau_s.clone(), 1 / steps
    for k in range(5, steps):
        euler = expected + (-0.5 - expected) * dtau / (1 - k * dtau)
        expected = torch.maximum(euler, (1 - alpha * dtau) * expected)
    torch.testing.assert_close(h_end, expected, rtol=0, atol=1e-6)  # the cuts aim 1e-7·(1 + |target|) above
    assert (h_end[started_unsafe] < 0).all() and (h_end[started_unsafe] > h_tau_s[started_unsafe]).all()


@pytest.mark.parametrize("name", sorted(BARRIERS))
def test_recovering_chunks_hold_the_flows_prediction_at_every_waypoint(name):
    """Recomputed from the iterates: a chunk that is or was unsafe (h < 0 at an active step so far,
    finite-time recovery, not passing through) is held where the flow will take it: its prediction of the
    final chunk after the step, P = z_k + (1 − τ_k)/Δτ · (z_{k+1} − z_k), has every waypoint ≥ 0 (the margin)
    at every recovering step, and at the last step P is the returned chunk; a safe step keeps the soft-min
    condition on h. cbf_residual reports exactly that deficit. Some recovering iterates are still inside the
    barrier: the noisy iterate is not pushed out ahead of the flow (a push that the flow's prediction then
    carried into the returned chunk, which ended further out than needed). Fails for a rule that holds the
    iterate, accepts on a weaker level (e.g. the soft-min or the mean waypoint) or ignores the target."""
    steps = 10
    _z, _, trace, zs, alpha = run("discrete", steps, BARRIERS[name])
    dtau, k_s = 1 / steps, 5
    inside_iterates, unsafe_before = 0, torch.zeros(32, dtype=torch.bool)
    for k in range(k_s, steps):
        h_k, h_next = chunk_h(zs[k], name), chunk_h(zs[k + 1], name)
        ahead = zs[k] + (1 - k * dtau) / dtau * (zs[k + 1] - zs[k])
        m_ahead, m_next = waypoint_h(ahead, name).amin(1), waypoint_h(zs[k + 1], name).amin(1)
        passing = trace.steps[k]["cbf_passing"]
        unsafe_before = unsafe_before | ((h_k < 0) & ~passing)  # once unsafe, a chunk is held to the end
        recovering = unsafe_before & ~passing
        torch.testing.assert_close(trace.steps[k]["cbf_recovering"], recovering)
        level = torch.where(recovering, m_ahead, h_next)
        target = torch.where(recovering, 0.0, (1 - alpha * dtau) * h_k)
        deficit = torch.where(passing, 0.0, torch.relu(target - level))
        torch.testing.assert_close(trace.steps[k]["cbf_residual"], deficit, rtol=0, atol=1e-9)
        assert (deficit[recovering] <= 1e-9).all()
        inside_iterates += int((recovering & (m_next < -1e-6)).sum())
    assert inside_iterates > 0
    assert (waypoint_h(zs[-1], name).amin(1) >= 0).all()


def test_the_iterates_before_tau_s_are_traced_and_bound_the_decay():
    """h at every step before τ_s (evaluated in one batch at τ_s) is each iterate's chunk barrier, h_start the
    noise's, and decay_M = max(0, max_k −(h_k − h_{k−1})/Δτ) over the steps up to τ_s (Theorem 3's M)."""
    _z, _, trace, zs, _ = run("discrete", 10, BARRIERS["sphere"])
    k_s, dtau = 5, 0.1
    hs = torch.stack([chunk_h(z, "sphere") for z in zs[: k_s + 1]])
    torch.testing.assert_close(trace.stack("h")[:k_s], hs[:k_s], rtol=0, atol=1e-12)
    torch.testing.assert_close(trace.summary["h_start"], hs[0], rtol=0, atol=1e-12)
    decay = torch.relu(-(hs[1:] - hs[:-1]) / dtau).amax(0)
    torch.testing.assert_close(trace.summary["decay_M"], decay, rtol=0, atol=1e-10)


def gaussian_across_wall(sig2: float):
    """The flow of Gaussian data (variance ``sig2``) about the chunk y = 2.5 − 0.06·exp(−4x²), which the wall
    y = 2.45 of these tests cuts: its chunk depends on the iterate, x̂₁ = E[x₁ | z_τ], as a trained policy's does."""
    x = torch.linspace(-2, 2, H, dtype=torch.float64)
    mu = torch.stack([x, 2.5 - 0.06 * torch.exp(-4 * x**2)], -1)

    def gaussian(z, tau, condition):
        t = tau.view(-1, 1, 1).double()
        x1 = mu + t * sig2 / (t * t * sig2 + (1 - t) ** 2) * (z - t * mu)
        return (x1 - z) / (1 - t).clamp_min(1e-3)

    return gaussian


def test_recovery_lands_a_chunk_at_the_margin_not_beyond():
    """A flow whose chunk depends on the iterate (Gaussian data: x̂₁ = E[x₁ | z_τ]), data 1–6 cm across a
    wall (h = y − 2.45), the noisy iterates ~1.2 across it at τ_s. Finite-time recovery brings every chunk
    to the wall and no further: min h of the returned chunks lies in [0, 0.01] and they move 2 mm on
    average from the unfiltered ones. Held on the iterate instead, the push that lifts the noisy iterate out
    is carried by the flow's prediction into the returned chunk (min h 0.025–0.035, 35 mm on average)."""
    steps, sig2 = 10, 0.05**2
    gaussian = gaussian_across_wall(sig2)
    wall = WallBarrier([0.0, 1.0], 2.45)
    z0 = torch.randn(64, H, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    cb = CBFFM(wall, KIN, alpha=7.2, kappa=KAPPA, tau_s=TAU_S, condition="discrete", recovery="finite_time")
    z, trace = Sampler(gaussian, steps, callbacks=[cb]).sample(z0=z0.clone())
    unfiltered, _ = Sampler(gaussian, steps).sample(z0=z0.clone())
    assert (wall.value(unfiltered, KIN).amin(1) < 0).sum() >= 60  # the data is across the wall
    assert bool(trace.steps[int(TAU_S * steps)]["cbf_recovering"].all())  # and so is every noisy iterate at τ_s
    m = wall.value(z, KIN).amin(1)
    assert (m >= 0).all() and (m <= 0.01).all(), (m.min(), m.max())
    assert (z - unfiltered).norm(dim=-1).mean() <= 0.005


class Shift(SamplerCallback):
    """Adds a constant velocity at the last step, after CBF-FM: the returned chunk is not z + vΔτ of that step."""

    def on_velocity(self, ctx):
        return torch.full_like(ctx.v, 0.05) if ctx.step == ctx.num_steps - 1 else None


@pytest.mark.parametrize("shifted", [False, True])
def test_end_levels_are_those_of_the_returned_chunk(shifted):
    """h_end and min_h_end are the returned chunk's, whether the last step's own evaluation of z + vΔτ is that
    chunk (a calm flow: nothing moves) or a later callback moved it."""
    far = LINE + torch.tensor([0.0, 5.0], dtype=torch.float64)  # well clear of the sphere
    z0 = torch.randn(4, H, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    cb = CBFFM(BARRIERS["sphere"], KIN, alpha=4.0, kappa=KAPPA, tau_s=TAU_S, condition="discrete")
    callbacks = [cb, Shift()] if shifted else [cb]
    z, trace = Sampler(lambda z, tau, c: (far - z) / (1 - tau.view(-1, 1, 1)), 5, callbacks=callbacks).sample(z0=z0)
    assert not any(bool(s["active"].any()) for s in trace.steps)
    active = [s for s in trace.steps if s["tau"] >= TAU_S]
    assert active and all((s["qp_status"] == OPTIMAL).all() and s["cbf_cuts"] == 0 for s in active)
    for counter in ("cbf_relaxed_steps", "cbf_singular_steps", "cbf_unmet_steps", "cbf_braked_steps"):
        assert (trace.summary[counter] == 0).all(), counter
    assert trace.summary["cbf_certified"].all()
    torch.testing.assert_close(trace.summary["h_end"], chunk_h(z, "sphere"), rtol=0, atol=1e-12)
    torch.testing.assert_close(trace.summary["min_h_end"], waypoint_h(z, "sphere").amin(1), rtol=0, atol=1e-12)


@pytest.mark.parametrize("waypoint_rows", [0, 8])
def test_noisy_chunks_across_a_wall_end_safe_within_the_cut_budget(waypoint_rows):
    """Gaussian data whose noisy waypoints (σ = 0.3) lie across a wall at many depths, no robot state to brake to.
    One soft-min cut lifts about one waypoint at a time, so 8 cuts a step leave chunks unsafe; once half the budget
    is spent, rows for the worst waypoints lift them together and every chunk ends safe, at every waypoint
    (recomputed here as y − 2.45), and certified."""
    steps, sig2 = 10, 0.3**2
    gaussian = gaussian_across_wall(sig2)
    wall = WallBarrier([0.0, 1.0], 2.45)
    z0 = torch.randn(64, H, 2, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    cb = CBFFM(wall, KIN, alpha=7.2, kappa=KAPPA, tau_s=TAU_S, condition="discrete", recovery="finite_time",
               sqp_iters=8, waypoint_rows=waypoint_rows)
    z, trace = Sampler(gaussian, steps, callbacks=[cb]).sample(z0=z0.clone())
    m = (z[..., 1] - 2.45).amin(1)
    cuts = [int(s.get("cbf_cuts", 0)) for s in trace.steps]
    assert max(cuts) <= 8
    if waypoint_rows == 0:  # the defect the rows fix
        assert (m < 0).sum() >= 10
        return
    assert (m >= -1e-9).all(), m.min()
    assert bool(trace.summary["cbf_certified"].all())
    assert int(trace.summary["cbf_unmet_steps"].sum()) == 0


def test_waypoint_rows_must_be_a_count():
    with pytest.raises(ValueError, match="waypoint_rows"):
        CBFFM(BARRIERS["wall"], KIN, waypoint_rows=-1)
    with pytest.raises(ValueError, match="waypoint_rows"):
        CBFFM(BARRIERS["wall"], KIN, waypoint_rows=2.5)
