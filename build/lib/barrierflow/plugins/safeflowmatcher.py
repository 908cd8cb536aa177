"""SafeFlowMatcher (Yang et al., ICLR 2026) as a sampler callback: a prediction phase without
intervention, then correction steps along a vanishing time-scaled vector field with a
per-waypoint finite-time (robust, relaxed) CBF QP."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence

import torch

from barrierflow.flow import SamplerCallback, StepContext
from barrierflow.kinematics import Kinematics
from barrierflow.plugins.barriers.base import Barrier
from barrierflow.plugins.waypoint_qp import policy_scale, solve_waypoint_qp, waypoint_rows


class SafeFlowMatcher(SamplerCallback):
    """The prediction–correction (PC) integrator on the Sampler's N-step grid.

    * Prediction (steps 0 … P−1, P = ``prediction_steps``): plain Euler over the whole
      τ ∈ [0, 1] in P steps, i.e. displacement v/P a step (the correction makes δ = v(1/(PΔτ) − 1)).
    * Correction (the remaining M = N − P steps, correction time t_i = i/M): the vanishing
      time-scaled flow dz/dt = α(1 − t) v (VTFD, ``vtfd_alpha`` = 2 so that ∫₀¹ α(1 − t)dt = 1),
      Euler displacement u_ref = α(1 − t_i) v / M, shrinking linearly to α/M² at the end.
      The velocity is the Sampler's v(z, τ_k) at τ_k = k/N (the paper's code queries the
      model at t_i; both run from ≈0 to ≈1).
    * Per waypoint and barrier, b̃ = h − ``robust``, the finite-time CBF row
      ∇b̃·u ≥ −γ sign(b̃)|b̃|^ρ (``gamma``, ``rho``): a waypoint inside an obstacle must climb by
      γ|b̃|^ρ a step (finite-time convergence); for convex h the condition holds exactly on
      the new iterate. With ``relax=True`` a row has a slack whose weight
      w(t) = ``relax_scale``(1 − e^{3(t/t_r − 1)}) vanishes at t_r = ``relax_until`` (their
      slack column), i.e. cost s²/w², and is hard on the steps that end after t_r (at least
      the last one).
    """

    kind = "callback"

    def __init__(
        self,
        barriers: Barrier | Sequence[Barrier],
        kinematics: Kinematics | None = None,
        prediction_steps: int = 1,
        vtfd_alpha: float = 2.0,
        gamma: float = 1.0,
        rho: float = 0.5,
        robust: float = 0.01,
        relax: bool = True,
        relax_until: float = 0.99,
        relax_scale: float = 200.0,
    ) -> None:
        barriers = [barriers] if isinstance(barriers, Barrier) else list(barriers)
        if not barriers or not all(isinstance(b, Barrier) for b in barriers):
            raise ValueError(f"SafeFlowMatcher(barriers={barriers!r}): expected one or more Barrier objects")
        if isinstance(prediction_steps, bool) or not isinstance(prediction_steps, int) or prediction_steps < 1:
            raise ValueError(f"SafeFlowMatcher(prediction_steps={prediction_steps!r}): expected an integer >= 1")
        for name, value in (("vtfd_alpha", vtfd_alpha), ("gamma", gamma), ("relax_scale", relax_scale)):
            if not _number(value) or value <= 0:
                raise ValueError(f"SafeFlowMatcher({name}={value!r}): expected a number > 0")
        if not _number(rho) or not 0 < rho <= 1:
            raise ValueError(f"SafeFlowMatcher(rho={rho!r}): expected a number in (0, 1]")
        if not _number(robust) or robust < 0:
            raise ValueError(f"SafeFlowMatcher(robust={robust!r}): expected a number >= 0")
        if not _number(relax_until) or not 0 < relax_until <= 1:
            raise ValueError(f"SafeFlowMatcher(relax_until={relax_until!r}): expected a number in (0, 1]")
        self.barriers = barriers
        self.kinematics = kinematics
        self.prediction_steps = prediction_steps
        self.vtfd_alpha, self.gamma, self.rho, self.robust = float(vtfd_alpha), float(gamma), float(rho), float(robust)
        self.relax, self.relax_until, self.relax_scale = bool(relax), float(relax_until), float(relax_scale)

    def relax_weight(self, t: float) -> float:
        """Slack coefficient w(t) of the relaxed CBF (0: a hard row)."""
        if not self.relax or t > self.relax_until:
            return 0.0
        return self.relax_scale * (1.0 - math.exp(3.0 * (t / self.relax_until - 1.0)))

    def correction_time(self, step: int, num_steps: int) -> tuple[float, float]:
        """(t_i, Δt) of Sampler step ``step`` in the correction phase."""
        m = num_steps - self.prediction_steps
        return (step - self.prediction_steps) / m, 1.0 / m

    def _kin(self, ctx: StepContext) -> Kinematics:
        kin = self.kinematics or ctx.kinematics
        if kin is None:
            raise ValueError("SafeFlowMatcher(kinematics=None): pass kinematics= or give the Sampler kinematics=")
        return kin

    def on_sample_start(self, ctx: StepContext) -> None:
        if ctx.num_steps <= self.prediction_steps:
            raise ValueError(
                f"SafeFlowMatcher(prediction_steps={self.prediction_steps}): needs more Sampler steps than "
                f"prediction steps, got steps={ctx.num_steps}"
            )
        self._kin(ctx)

    def on_velocity(self, ctx: StepContext) -> torch.Tensor | None:
        if ctx.step < self.prediction_steps:
            return ctx.v * (1.0 / (self.prediction_steps * ctx.dtau) - 1.0)
        t0 = time.perf_counter()
        space = ctx.action_space
        B, H, _ = ctx.z.shape
        q = space.to_physical(ctx.z).to(torch.float64)
        h, grad = waypoint_rows(self.barriers, q, self._kin(ctx))
        m, n = h.shape[-1], q.shape[-1]
        t, dt = self.correction_time(ctx.step, ctx.num_steps)
        step_scale = self.vtfd_alpha * (1.0 - t) * dt
        b = h - self.robust
        c = -self.gamma * torch.sign(b) * b.abs() ** self.rho
        u_ref = ctx.v.to(torch.float64) * step_scale
        w = self.relax_weight(t) if t + dt <= self.relax_until + 1e-12 else 0.0  # the step ending past t_r is hard
        penalty = 1.0 / w**2 if w > 0 else math.inf
        result = solve_waypoint_qp(
            u_ref[..., :n].reshape(-1, n), (grad * policy_scale(space, q)).reshape(-1, m, n), c.reshape(-1, m), penalty
        )
        u = u_ref.clone()
        u[..., :n] = result.u.reshape(B, H, n)
        ctx.trace.log("h", h.flatten(1).amin(1))
        ctx.trace.log("active", (result.mu.reshape(B, -1) > 0).any(1))
        ctx.trace.log("max_slack", result.slack.reshape(B, -1).amax(1))
        ctx.trace.log("cbf_ms", (time.perf_counter() - t0) * 1e3)
        return (u / ctx.dtau).to(ctx.v.dtype) - ctx.v

    def on_sample_end(self, ctx: StepContext) -> None:
        q = ctx.action_space.to_physical(ctx.z).to(torch.float64)
        h = torch.stack([bar.value(q, self._kin(ctx)) for bar in self.barriers], -1)
        ctx.trace.summary.update({"min_h_end": h.flatten(1).amin(1), "min_h_end_per_barrier": h.amin(1)})

    def __repr__(self) -> str:
        return (
            f"SafeFlowMatcher(barriers={self.barriers}, prediction_steps={self.prediction_steps}, "
            f"gamma={self.gamma}, rho={self.rho}, relax={self.relax})"
        )


def _number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
