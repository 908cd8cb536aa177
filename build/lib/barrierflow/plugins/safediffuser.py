"""SafeDiffuser (Xiao et al., ICLR 2025) as a sampler callback: a per-waypoint invariance QP
at every denoising step, in its robust (RoS), relaxed (ReS) and time-varying (TVS) forms."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Literal

import torch

from barrierflow.flow import SamplerCallback, StepContext
from barrierflow.kinematics import Kinematics
from barrierflow.plugins.barriers.base import Barrier
from barrierflow.plugins.waypoint_qp import policy_scale, solve_waypoint_qp, waypoint_rows

Variant = Literal["ros", "res", "tvs"]


class SafeDiffuser(SamplerCallback):
    """Keep every waypoint of every intermediate sample in the (robust) safe set.

    For each waypoint i and barrier j, with the step's displacement u_i = (v_i + δ_i)Δτ and
    b̃ = h − ``robust`` (SafeDiffuser's robust term), the closed-loop QP of the paper
    ``min ‖u − u_ref‖²  s.t.  ∇b̃·u ≥ −k b̃`` (their discrete invariance condition with gain
    ``k`` per step; the peers' code uses k = 1). Because the QP is posed in the policy's
    (normalised) space, as in their code, the rows are ∇_q h ⊙ ∂q/∂z.

    * ``ros`` (robust-safe): the rows are hard at every step. For convex h (spheres,
      even superellipses) the linearisation under-estimates h, so after every step
      b̃_i(z_{k+1}) ≥ (1 − k) b̃_i(z_k) exactly: a waypoint once safe stays safe, which is
      also what traps waypoints at the obstacle boundary.
    * ``res`` (relaxed-safe): on steps that end at τ ≤ ``relax_until`` each row has a slack
      s ≥ 0 with cost ``relax_penalty``·s² (their code: slack coefficient 100 → penalty 1e-4),
      hard after (their last 10 of 256 steps; at least the last step with fewer steps).
    * ``tvs`` (time-varying): the barrier grows in over the sampling, b̃_τ = b̃ + ``offset``·
      (1 − σ(``steepness``(τ − ``bias``))) (their σ(5 − t) over 256 steps), and the rows
      enforce b̃_{τ_{k+1}}(z_{k+1}) ≥ (1 − k) b̃_{τ_k}(z_k) with the exact change of the
      time term in place of their derivative.
    """

    kind = "callback"

    def __init__(
        self,
        barriers: Barrier | Sequence[Barrier],
        kinematics: Kinematics | None = None,
        variant: Variant = "ros",
        gain: float = 1.0,
        robust: float = 0.01,
        relax_until: float = 1.0 - 10 / 256,
        relax_penalty: float = 1e-4,
        offset: float = 1.0,
        steepness: float = 256.0,
        bias: float = 1.0 - 5 / 256,
    ) -> None:
        barriers = [barriers] if isinstance(barriers, Barrier) else list(barriers)
        if not barriers or not all(isinstance(b, Barrier) for b in barriers):
            raise ValueError(f"SafeDiffuser(barriers={barriers!r}): expected one or more Barrier objects")
        if variant not in ("ros", "res", "tvs"):
            raise ValueError(f"SafeDiffuser(variant={variant!r}): expected 'ros', 'res' or 'tvs'")
        for name, value, lo, hi in (
            ("gain", gain, 0.0, 1.0),
            ("robust", robust, 0.0, math.inf),
            ("relax_until", relax_until, 0.0, 1.0),
            ("offset", offset, 0.0, math.inf),
            ("bias", bias, 0.0, 1.0),
        ):
            if not _number(value) or not lo <= value <= hi or (name == "gain" and value == 0):
                raise ValueError(f"SafeDiffuser({name}={value!r}): expected a number in [{lo}, {hi}]")
        for name, value in (("relax_penalty", relax_penalty), ("steepness", steepness)):
            if not _number(value) or value <= 0:
                raise ValueError(f"SafeDiffuser({name}={value!r}): expected a number > 0")
        self.barriers = barriers
        self.kinematics = kinematics
        self.variant = variant
        self.gain, self.robust = float(gain), float(robust)
        self.relax_until, self.relax_penalty = float(relax_until), float(relax_penalty)
        self.offset, self.steepness, self.bias = float(offset), float(steepness), float(bias)

    def time_shift(self, tau: float) -> float:
        """TVS: how much the barrier is lowered at τ (0 for RoS and ReS)."""
        if self.variant != "tvs":
            return 0.0
        return self.offset * (1.0 - 1.0 / (1.0 + math.exp(-self.steepness * (tau - self.bias))))

    def _kin(self, ctx: StepContext) -> Kinematics:
        kin = self.kinematics or ctx.kinematics
        if kin is None:
            raise ValueError("SafeDiffuser(kinematics=None): pass kinematics= or give the Sampler kinematics=")
        return kin

    def on_sample_start(self, ctx: StepContext) -> None:
        ctx.scratch["safediffuser_slack_steps"] = torch.zeros(ctx.batch_size, dtype=torch.long)

    def on_velocity(self, ctx: StepContext) -> torch.Tensor | None:
        t0 = time.perf_counter()
        space, kin = ctx.action_space, self._kin(ctx)
        B, H, _ = ctx.z.shape
        q = space.to_physical(ctx.z).to(torch.float64)
        h, grad = waypoint_rows(self.barriers, q, kin)
        m, n = h.shape[-1], q.shape[-1]
        scale = policy_scale(space, q)
        b_now = h - self.robust + self.time_shift(ctx.tau)
        c = -self.gain * b_now - (self.time_shift(ctx.tau_next) - self.time_shift(ctx.tau))
        A = grad * scale
        u_ref = ctx.v[..., :n].to(torch.float64) * ctx.dtau
        relaxed = self.variant == "res" and ctx.tau_next <= self.relax_until + 1e-12
        penalty = self.relax_penalty if relaxed else math.inf
        result = solve_waypoint_qp(u_ref.reshape(-1, n), A.reshape(-1, m, n), c.reshape(-1, m), penalty)
        delta = torch.zeros_like(ctx.v)
        delta[..., :n] = ((result.u.reshape(B, H, n) - u_ref) / ctx.dtau).to(ctx.v.dtype)
        slack = result.slack.reshape(B, H, m)
        ctx.scratch["safediffuser_slack_steps"] += (slack.flatten(1).amax(1) > 0).long()
        ctx.trace.log("h", h.flatten(1).amin(1))
        ctx.trace.log("active", (result.mu.reshape(B, -1) > 0).any(1))
        ctx.trace.log("active_rows", (result.mu.reshape(B, -1) > 0).sum(1))
        ctx.trace.log("max_slack", slack.flatten(1).amax(1))
        ctx.trace.log("cbf_ms", (time.perf_counter() - t0) * 1e3)
        return delta

    def on_sample_end(self, ctx: StepContext) -> None:
        q = ctx.action_space.to_physical(ctx.z).to(torch.float64)
        h = torch.stack([bar.value(q, self._kin(ctx)) for bar in self.barriers], -1)
        ctx.trace.summary.update(
            {
                "min_h_end": h.flatten(1).amin(1),
                "min_h_end_per_barrier": h.amin(1),
                "safediffuser_variant": self.variant,
                "safediffuser_slack_steps": ctx.scratch["safediffuser_slack_steps"],
            }
        )

    def __repr__(self) -> str:
        return f"SafeDiffuser(variant={self.variant!r}, barriers={self.barriers}, gain={self.gain})"


def _number(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
