"""Barrier-enhanced flow matching (CBF-FM): the in-loop safety callback of Algorithm 1."""

from __future__ import annotations

import functools
import math
import numbers
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import torch

from barrierflow.flow import SamplerCallback, StepContext
from barrierflow.flow.trace import SampleTrace
from barrierflow.kinematics import Kinematics
from barrierflow.plugins.aggregate import chunk_barrier, chunk_barrier_by_barrier, chunk_barrier_value, soft_min
from barrierflow.plugins.barriers.base import Barrier, Barriers
from barrierflow.plugins.qp import RELAXED, SINGULAR, ChunkQP, CutRows, QPResult, project_halfspace
from barrierflow.plugins.terms import Smoothing, VelocityBox

MAX_KAPPA = 1e12  #: largest LSE sharpness κ (``eq_log_exp``) whose κ·h stays finite for any sane barrier value
Condition = Literal["continuous", "discrete"]
Recovery = Literal["none", "finite_time"]


class CBFFM(SamplerCallback):
    """Correct the flow velocity for τ ≥ τ_s so that the chunk barrier stays safe.

    The chunk barrier h(z) is the LSE soft-min (``eq_log_exp``) of every barrier at every
    waypoint, in physical units (through the sampler's action space). Per active step:

    * ``condition="continuous"`` (the paper's ``eq_fm_cbf``): ∂h/∂z·(v + δ) ≥ −α h(z).
      Guarantees h ≥ (h₀ − Mτ_s)e^{−α(1−τ_s)} for the exact ODE (Theorem 3); an Euler
      step of size Δτ adds an O(Δτ²) error, which at π0's 10 steps with a concentrated
      flow (v ≈ (x₁ − z)/(1 − τ)) can end chunks unsafe.
    * ``condition="discrete"`` (ours, for few-step samplers): h(z_{k+1}) ≥ (1 − αΔτ) h(z_k)
      for the Euler iterate itself, needs αΔτ < 1. The constraint is linearised at the
      predicted iterate z + vΔτ and re-linearised at the new iterate up to ``sqp_iters``
      times. Guarantee: the chunk barrier after the step is ≥ the target up to the final
      linearisation residual (reported as ``cbf_residual``; exactly zero when h is affine
      in z, e.g. one wall on a point robot and one waypoint), so by induction
      h(z₁) ≥ (1 − αΔτ)^K h(z_{τ_s}); and min over waypoints ≥ h(z) (Theorem 1).

    Without ``terms`` the step uses the closed form ``eq_qp_sol``; with
    :class:`Smoothing` and/or :class:`VelocityBox` it solves ``eq_fm_cbf_const`` with a
    structured active-set solver. If the box makes the barrier row infeasible the row is
    relaxed with a large quadratic slack weight (``relax_weight``), flagged RELAXED and
    counted in ``trace.summary["cbf_relaxed_steps"]``; a vanishing ∇h (Corollary 1's
    singular case) is flagged SINGULAR and counted — never a crash or NaN. ``pinned`` names
    waypoints the sampler inpaints (a planner's start and goal): the discrete step's QP holds them
    (:class:`~barrierflow.plugins.qp.CutRows`), so its smoothing and its certificate see the chunk
    the sampler returns instead of ends that the inpainting then moves back.

    When the chunk is unsafe at τ_s (h < 0, noise inside an obstacle) both conditions only
    *approach* the safe set (h_{k+1} ≥ (1 − αΔτ)h_k with h < 0 stays negative).
    ``recovery="finite_time"`` instead brings it to ``margin`` within the remaining steps
    (continuous: rate (margin − h)/(1 − τ) on h; discrete: from the first unsafe step on, the flow's
    prediction of the final chunk after the step is held at ``margin`` at every waypoint, linearised in
    the barriers' distance form, and the last step's prediction is the returned chunk), reported per
    step as ``cbf_recovering``.

    A chunk that is inside the barrier while the flow is carrying it out — the flow's own
    prediction of the final chunk, z + (1 − τ)v (in the box), is safe — is left to the flow
    (``cbf_passing``): holding it to an approach would push it back along ∇h against the flow
    and end unsafe a chunk the unfiltered flow ends safe. ``summary["cbf_certified"]`` marks the
    chunks the discrete condition checked at its last step (slowed down towards holding a safe robot
    state where a waypoint was unsafe) whose returned chunk has h ≥ 0 at every waypoint, evaluated on
    the chunk the sampler returns (a correction large enough to round differently in the policy's
    space cannot certify an iterate it does not return);
    ``cbf_unmet_steps`` counts the steps whose target stayed unmet after the cuts and the brake.
    A recovering chunk whose target half the ``sqp_iters`` cuts have not met gets rows for its
    ``waypoint_rows`` lowest waypoints in every further cut (:meth:`_waypoint_rows`; 0: soft-min rows only).
    A step whose cuts overshot its target (a cut linearised deep inside a curved barrier) takes the least
    fraction of its correction that still meets it (:meth:`_pull_back`; ``cbf_pulled_steps``).
    """

    kind = "callback"

    def __init__(
        self,
        barriers: Barrier | Sequence[Barrier],
        kinematics: Kinematics | None = None,
        alpha: float = 1.0,
        kappa: float = 50.0,
        tau_s: float = 0.5,
        terms: Sequence[Smoothing | VelocityBox] = (),
        condition: Condition = "continuous",
        sqp_iters: int = 8,
        recovery: Recovery = "none",
        margin: float = 0.0,
        relax_weight: float = 1e8,
        pinned: Sequence[int] = (),
        waypoint_rows: int = 8,
    ) -> None:
        barriers = [barriers] if isinstance(barriers, Barrier) else list(barriers)
        if not barriers:
            raise ValueError("CBFFM(barriers=[]): at least one barrier is required")
        for i, bar in enumerate(barriers):
            if not isinstance(bar, Barrier):
                raise ValueError(f"CBFFM(barriers[{i}]): expected a Barrier, got {type(bar).__name__}")
        if not _finite_number(alpha) or alpha <= 0:
            raise ValueError(f"CBFFM(alpha={alpha!r}): alpha must be > 0")
        if not _finite_number(kappa) or not 0 < kappa <= MAX_KAPPA:
            raise ValueError(
                f"CBFFM(kappa={kappa!r}): kappa must lie in (0, {MAX_KAPPA:g}] (beyond, κ·h overflows and the "
                "soft-min is numerically a hard min)"
            )
        if not _finite_number(tau_s) or not 0.0 <= tau_s <= 1.0:
            raise ValueError(f"CBFFM(tau_s={tau_s!r}): tau_s must lie in [0, 1]")
        if condition not in ("continuous", "discrete"):
            raise ValueError(f"CBFFM(condition={condition!r}): expected 'continuous' or 'discrete'")
        if recovery not in ("none", "finite_time"):
            raise ValueError(f"CBFFM(recovery={recovery!r}): expected 'none' or 'finite_time'")
        if not isinstance(sqp_iters, int) or sqp_iters < 1:
            raise ValueError(f"CBFFM(sqp_iters={sqp_iters!r}): expected an integer >= 1")
        if isinstance(waypoint_rows, bool) or not isinstance(waypoint_rows, int) or waypoint_rows < 0:
            raise ValueError(f"CBFFM(waypoint_rows={waypoint_rows!r}): expected an integer >= 0")
        if not _finite_number(margin) or margin < 0:
            raise ValueError(f"CBFFM(margin={margin!r}): expected a number >= 0")
        if any(isinstance(i, bool) or not isinstance(i, numbers.Integral) for i in pinned):
            raise ValueError(f"CBFFM(pinned={list(pinned)!r}): expected waypoint indices")
        self.barriers = barriers
        self._barriers = Barriers(barriers)  # every barrier at once, barrier after barrier (fused where it can)
        self.kinematics = kinematics
        self.alpha = float(alpha)
        self.kappa = float(kappa)
        self.tau_s = float(tau_s)
        self.condition = condition
        self.sqp_iters = sqp_iters
        self.waypoint_rows = waypoint_rows
        self.recovery = recovery
        self.margin = float(margin)
        self.smoothing, self.box = _split_terms(terms)
        self.pinned = tuple(int(i) for i in pinned)
        if self.pinned and (condition != "discrete" or self.box is not None):
            raise ValueError(f"CBFFM(pinned={list(self.pinned)}): pinned waypoints need condition='discrete' and "
                             "no VelocityBox")
        self._of_prediction = self.smoothing is not None and self.smoothing.of == "prediction"
        self._hold_ahead = condition == "discrete" and recovery == "finite_time"  # recovering chunks: P(y) held
        if self._of_prediction and self.box is not None:
            raise ValueError("CBFFM(terms=...): Smoothing(of='prediction') needs no VelocityBox")
        # Shared by every run of this instance and never changed after this: per-run state lives in
        # ``ctx.scratch`` (:class:`_Run`), so one instance may serve interleaved samplers.
        self.qp = None
        self._cut_qp = ChunkQP(relax_weight=relax_weight)
        terms_qp = None
        if self.smoothing is not None or self.box is not None:
            terms_qp = dict(
                dt=(self.smoothing or self.box).dt,
                smoothing=self.smoothing.weight if self.smoothing else 0.0,
                relax_weight=relax_weight,
                smooth_correction=self.smoothing is not None and self.smoothing.of == "correction",
                anchor_correction=self.smoothing is not None and self.smoothing.anchor,
                smooth_prediction=self._of_prediction,
            )
            self.qp = ChunkQP(**terms_qp, vmin=None if self.box is None else self.box.vmin,
                              vmax=None if self.box is None else self.box.vmax)
        # The box bounds the returned chunk only (the last step's iterate, the paper's z(τ = 1)): the steps
        # before it solve the same QP without the box (see VelocityBox); None: no smoothing (closed form, cut QP).
        self._qp_unboxed = self.qp
        if self.box is not None:
            self._qp_unboxed = ChunkQP(**terms_qp) if self.smoothing is not None else None
        self._scratch_key = f"CBFFM@{id(self):x}"

    # -- barrier evaluation -------------------------------------------------------------
    def _kin(self, ctx: StepContext) -> Kinematics:
        kin = self.kinematics or ctx.kinematics
        if kin is None:
            raise ValueError("CBFFM(kinematics=None): pass kinematics= or give the Sampler kinematics=")
        return kin

    def chunk_h(self, q: torch.Tensor, kin: Kinematics) -> torch.Tensor:
        """Chunk barrier h(z) (B,) of physical chunks q (B, H, n)."""
        return chunk_barrier_value(self.waypoint_h(q, kin), self.kappa)

    def waypoint_h(self, q: torch.Tensor, kin: Kinematics) -> torch.Tensor:
        """Exact per-waypoint barrier values (B, H, m) of every barrier."""
        if len(self.barriers) == 1:  # a view instead of a copy
            return self.barriers[0].value(q, kin).unsqueeze(-1)
        return torch.stack([bar.value(q, kin) for bar in self.barriers], dim=-1)

    def chunk_h_and_grad(self, q: torch.Tensor, kin: Kinematics) -> tuple[torch.Tensor, torch.Tensor]:
        """Chunk barrier (B,) and ∂h/∂z (B, H, n) (``eq_log_exp``, ``eq_log_exp_deriv``)."""
        return chunk_barrier(*self.waypoint_h_and_grad(q, kin), self.kappa)

    def waypoint_h_and_grad(self, q: torch.Tensor, kin: Kinematics) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-waypoint values (B, H, m) and gradients ∇_q h (B, H, m, n) of every barrier."""
        if len(self.barriers) == 1:  # views instead of copies
            h, g = self.barriers[0].evaluate(q, kin)
            return h.unsqueeze(-1), g.unsqueeze(-2)
        hs, gs = zip(*(bar.evaluate(q, kin) for bar in self.barriers), strict=True)
        return torch.stack(hs, -1), torch.stack(gs, -2)

    def _timed_h(self, run: _Run, q: torch.Tensor, kin: Kinematics) -> torch.Tensor:
        t0 = time.perf_counter()
        out = self.chunk_h(q, kin)
        run.kin_s += time.perf_counter() - t0
        return out

    def _timed_h_and_grad(self, run: _Run, q: torch.Tensor, kin: Kinematics) -> tuple[torch.Tensor, torch.Tensor]:
        t0 = time.perf_counter()
        out = self.chunk_h_and_grad(q, kin)
        run.kin_s += time.perf_counter() - t0
        return out

    def _timed_waypoints(self, run: _Run, q: torch.Tensor, kin: Kinematics) -> tuple[torch.Tensor, torch.Tensor]:
        """Every barrier's values (B, m, H) and gradients (B, m, H, n), barrier after barrier (blocks, not the
        per-waypoint interleaving of :meth:`waypoint_h_and_grad`, whose copies cost more than the values)."""
        t0 = time.perf_counter()
        out = self._barriers.evaluate(q, kin)
        run.kin_s += time.perf_counter() - t0
        return out

    def _timed_levels(self, run: _Run, q: torch.Tensor, kin: Kinematics) -> tuple[torch.Tensor, torch.Tensor]:
        """The chunk barrier h(z) (``eq_log_exp``) and the exact minimum over waypoints and barriers (B,),
        from one evaluation of the waypoints."""
        t0 = time.perf_counter()
        out = self._levels(self._values(q, kin))
        run.kin_s += time.perf_counter() - t0
        return out

    def _levels(self, values: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The chunk barrier h(z) and the exact minimum (…,) of every barrier's values at every waypoint (…, m·H):
        (B,) of one batch of chunks, or (k, B) of k batches at once."""
        return soft_min(values, self.kappa), values.amin(-1)

    def _values(self, q: torch.Tensor, kin: Kinematics) -> torch.Tensor:
        """Every barrier's values at every waypoint (B, m·H), barrier after barrier: what a soft-min or the
        exact minimum over waypoints and barriers needs, without interleaving them per waypoint."""
        return self._barriers.values(q, kin).flatten(1)

    def _certified_level(self, run: _Run, q: torch.Tensor, kin: Kinematics, recovering: torch.Tensor) -> torch.Tensor:
        """What a discrete step certifies (B,): the exact minimum m for ``recovering`` chunks, else h."""
        soft, exact = self._timed_levels(run, q, kin)
        return torch.where(recovering, exact, soft)

    def _level(self, per_waypoint: torch.Tensor, recovering: torch.Tensor,
               all_recovering: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """:meth:`_certified_level` (B,) and the exact minimum (B,) from every barrier's values at every waypoint
        (any layout with the batch first: (B, H, m), or (B, m, H) as :meth:`_timed_waypoints` returns them)."""
        exact = per_waypoint.flatten(1).amin(1)
        if all_recovering:
            return exact, exact
        return torch.where(recovering, exact, chunk_barrier_value(per_waypoint, self.kappa)), exact

    # -- hooks --------------------------------------------------------------------------
    def on_sample_start(self, ctx: StepContext) -> None:
        if self.condition == "discrete" and self.alpha * ctx.dtau >= 1.0:
            raise ValueError(
                f"CBFFM(alpha={self.alpha}): the discrete condition needs alpha·Δτ < 1, "
                f"got {self.alpha * ctx.dtau:.3g} with {ctx.num_steps} steps; lower alpha or add steps"
            )
        box_steps = None
        if self.box is not None:
            box_steps = tuple(b * self.box.dt for b in self.box.bounds(ctx.action_space.dim))
            if self.box.from_state and ctx.robot_state is None:
                raise ValueError("VelocityBox(from_state=True): pass robot_state= to Sampler.sample")
        kin, space = self._kin(ctx), ctx.action_space
        if ctx.z.shape[-1] != space.policy_dim or space.dim != kin.dof:  # fail before the first step, naming it
            kin.check_q(space.to_physical(ctx.z))
        first_active = next((k for k in range(ctx.num_steps) if k * ctx.dtau >= self.tau_s - 1e-9), ctx.num_steps)
        zero = torch.zeros(ctx.batch_size, dtype=torch.float64, device=ctx.z.device)
        ctx.scratch[self._scratch_key] = _Run(first_active, box_steps, zero)

    def _run(self, ctx: StepContext) -> _Run:
        run = ctx.scratch.get(self._scratch_key)
        if run is None:
            raise RuntimeError("CBFFM: on_sample_start was not called for this sampling run")
        return run

    def on_velocity(self, ctx: StepContext) -> torch.Tensor | None:
        run = self._run(ctx)
        kin = self._kin(ctx)
        if ctx.step < run.first_active:
            run.pending.append(ctx.z)  # h of the iterates before τ_s: evaluated in one batch at τ_s
            ctx.trace.log("active", run.inactive)
            return None
        space, B = ctx.action_space, ctx.batch_size
        last = ctx.step == ctx.num_steps - 1
        if self.condition == "discrete":
            # Every policy-space chunk the step evaluates, in one conversion: the iterates before τ_s (at the first
            # active step), this one and, at the last step, the sampler's final chunk should the step move nothing.
            end = ctx.z + ctx.v * ctx.dtau if last else None
            policy = [*run.pending, ctx.z, *(() if end is None else (end,))]
            physical = space.to_physical(torch.cat(policy) if len(policy) > 1 else ctx.z).to(torch.float64)
            k = len(run.pending)  # the row blocks of ``physical``: the iterates before τ_s, q, the final chunk
            q = physical[k * B:(k + 1) * B]
        else:
            q = space.to_physical(ctx.z).to(torch.float64)
        t0 = time.perf_counter()
        run.kin_s, run.cuts = 0.0, 0
        boxed = self.box is not None and last
        if boxed and run.qp is not self.qp:
            run.warm = None  # the box path's active sets are not the box-free solve's
        run.qp, run.boxed = (self.qp, True) if boxed else (self._qp_unboxed, False)
        dq = space.velocity_to_physical(ctx.v).to(torch.float64)
        y0 = q + dq * ctx.dtau
        start = ctx.robot_state.to(torch.float64) if boxed and self.box.from_state else None
        # Smoothing(of="prediction"): y is smoothed about (1 − Δτ/(1 − τ)) z (ChunkQP.rows)
        centre = q * (1.0 - 1.0 / ctx.steps_left) if self._of_prediction else None
        if self.condition == "continuous":
            h, grad = self._timed_h_and_grad(run, q, kin)
            self._settle(run, ctx, kin, h)
            passing = self._passing_through(run, q, dq, h, ctx, kin, start)
        else:
            # The discrete condition needs no Jacobian here: h of the chunk, of the flow's prediction
            # (pass-through) and of the terms-only iterate (first cut), with the iterates before τ_s
            # at the first active step, in one batched evaluation.
            # With finite-time recovery also the terms-only iterate's prediction (a recovering chunk's level).
            # A chunk held on its prediction from an earlier step on needs no level of the terms-only iterate itself.
            cuts, free, base, solve_s = self._terms_only(run, y0, ctx.dtau, start, centre)
            x1 = q + (ctx.steps_left * ctx.dtau) * dq
            chunks = [physical[:(k + 1) * B], x1]  # rows k: q, k + 1: x1, k + 2: base (or the prediction if held)
            if not (self._hold_ahead and run.held):
                chunks.append(base)
            if self._hold_ahead:
                chunks.append(torch.lerp(q, base, float(ctx.steps_left)))
            ahead_row = k + len(chunks) - 1  # the terms-only iterate's prediction (with finite-time recovery)
            if end is not None:
                chunks.append(physical[(k + 1) * B:])
            t1 = time.perf_counter()
            values = self._values(torch.cat(chunks), kin)
            soft, exact = self._levels(values.view(-1, B, values.shape[-1]))  # (rows, B)
            softs, exacts = soft.unbind(0), exact.unbind(0)  # the rows, without an indexing operation each
            if end is not None:
                run.end = end, softs[-1], exacts[-1]
            run.kin_s += time.perf_counter() - t1
            h = softs[k]
            self._settle(run, ctx, kin, h, soft[:k + 1])
            # Read on the host (the discrete step syncs anyway): a step with no chunk inside the barrier, the
            # usual case, skips the pass-through test and the recovery masks (the same values).
            inside = h < 0
            any_inside = bool(inside.any())
            passing = (self._passing_through(run, q, dq, h, ctx, kin, start, x1=(x1, softs[k + 1]), inside=inside)
                       if any_inside else run.inactive)
            base_levels = (base, softs[k + 2], exacts[k + 2])  # (row k + 1 is read by the pass-through test only)
        run.active_steps += 1
        # Whether a chunk passes through (the continuous step assumes so): the uniform masks skip their selections.
        any_passing = self.condition == "continuous" or (any_inside and bool(passing.any()))
        if self.condition == "continuous":
            recovering = (h < 0) & ~passing if self.recovery == "finite_time" else torch.zeros_like(h, dtype=torch.bool)
            result, y, residual, solve_s = self._continuous_step(run, ctx, q, h, grad, y0, recovering, passing, start,
                                                                 centre)
        else:  # once unsafe, a chunk is held on its prediction to the end
            staying = ~passing if any_passing else None
            if self.recovery == "finite_time" and any_inside:  # else no chunk turns recovering at this step
                run.recovering = run.recovering | (inside if staying is None else inside & staying)
                count = int(run.recovering.sum())
                run.held, run.ever_recovering = count == B, count > 0
            recovering = run.recovering if staying is None else run.recovering & staying
            result, y, residual, solve_s = self._discrete_step(
                run, ctx, kin, q, h, y0, recovering, passing, start, cuts, free, base_levels,
                exacts[ahead_row] if self._hold_ahead else None, solve_s, any_passing, run.ever_recovering)
        if result.status is not run.optimal:  # a step that solved nothing is OPTIMAL: nothing to count
            run.relaxed = run.relaxed + (result.status == RELAXED)
            run.singular = run.singular + (result.status == SINGULAR)
        closed_form = run.qp is None and self.condition == "continuous"  # eq_qp_sol: y = y0 + μa
        ctx.trace.log("h", h)
        unmoved = y is y0 and result.mu is run.zero  # no cut, brake or solve moved y0: δ = 0, returned as None
        if unmoved:
            delta_phys, moved = None, run.inactive
        else:
            delta_phys = (y - y0) / ctx.dtau
            mu = result.mu if result.mu.dim() == 1 else result.mu.sum(1)
            moved = mu > 0 if closed_form else (mu > 0) | (delta_phys.flatten(1).abs().amax(1) > 0)
        ctx.trace.log("active", moved)
        ctx.trace.log("qp_status", result.status)
        ctx.trace.log("solve_ms", solve_s * 1e3)
        ctx.trace.log("cbf_ms", (time.perf_counter() - t0) * 1e3)
        ctx.trace.log("kin_ms", run.kin_s * 1e3)  # barrier values and Jacobians (forward kinematics)
        if self.condition == "discrete":
            ctx.trace.log("cbf_cuts", run.cuts)
        if residual is not None:
            ctx.trace.log("cbf_residual", residual)
            if residual is not run.zero:  # a met target leaves no residual
                run.unmet = run.unmet + (residual > 0)
        if self.recovery == "finite_time":
            ctx.trace.log("cbf_recovering", recovering)
        ctx.trace.log("cbf_passing", passing)
        return None if unmoved else space.velocity_from_physical(delta_phys).to(ctx.v.dtype)

    def _settle(self, run: _Run, ctx: StepContext, kin: Kinematics, h: torch.Tensor | None,
                seq: torch.Tensor | None = None) -> None:
        """Once, at the first active step (``h`` its chunk's h) or at the end (None: never active): h of the
        iterates before τ_s into the run and the trace; ``seq`` (k_s + 1, B): theirs and h, when already evaluated."""
        if run.h_start is not None:
            return
        if seq is None:
            seq = run.zero[:0, None].expand(0, ctx.batch_size)
            if run.pending:
                z = ctx.action_space.to_physical(torch.cat(run.pending)).to(torch.float64)
                seq = self._timed_levels(run, z, kin)[0].view(-1, ctx.batch_size)
            if h is not None:
                seq = torch.cat([seq, h[None]])
        run.settle(seq, h is not None, ctx.trace, ctx.dtau)

    def _passing_through(self, run, q, dq, h, ctx, kin, start, x1=None, inside=None) -> torch.Tensor:
        """Samples (B,) inside the barrier (h < 0) whose flow already carries them out: the flow's own
        prediction of the final chunk, x̂₁ = z + (1 − τ)v — projected into the velocity box when
        outside it, where the box, not the flow, decides where the chunk ends — is safe (h ≥ margin).

        The barrier row is dropped for them. Holding such a chunk to a monotone approach instead
        pushes it back along ∇h against a flow that would pass through the zone, and the push
        outlives the step: the filter then ends unsafe a chunk the unfiltered flow ends safe
        (issue 14). At the last step x̂₁ is the Euler iterate itself, so the gate is exact there.
        ``x1``: the unprojected prediction and its h, when already evaluated; ``inside``: h < 0, when known.
        """
        inside = h < 0 if inside is None else inside
        x1, h_x1 = (q + (ctx.steps_left * ctx.dtau) * dq, None) if x1 is None else x1
        if run.boxed:
            outside_box = inside & ~self._in_box(run, x1, start)
            if bool(outside_box.any()):
                boxed = run.qp.solve(x1, torch.zeros_like(x1), torch.full_like(h, -1.0), ctx.dtau, start=start).y
                x1, h_x1 = torch.where(outside_box[:, None, None], boxed, x1), None
        return inside & ((self._timed_h(run, x1, kin) if h_x1 is None else h_x1) >= self.margin)

    def _continuous_step(self, run, ctx, q, h, grad, y0, recovering, passing, start, centre):
        """``eq_fm_cbf``: ∂h/∂z·(v + δ) ≥ −α h, one row at the current chunk (none when passing through)."""
        rate = -self.alpha * h
        if self.recovery == "finite_time":
            rate = torch.where(recovering, torch.maximum(rate, (self.margin - h) / (ctx.steps_left * ctx.dtau)), rate)
        b = (grad * q).flatten(1).sum(1) + rate * ctx.dtau
        keep = ~passing
        grad, b = grad * keep[:, None, None], torch.where(keep, b, -1.0)  # the row 0 ≥ −1: always met
        result, solve_s = self._solve(run, y0, grad, b, ctx.dtau, start, centre)
        return result, result.y, None, solve_s

    def _terms_only(self, run, y0, dtau, start, centre):
        """The step's QP (its cut rows, empty) and the terms-only iterate: the QP without a barrier row,
        y0 itself unless a box or the paper's chunk smoothing moves it (then also its result)."""
        t0 = time.perf_counter()
        # Rows only grow within the step: the QP keeps each row's share of the solve (CutRows), set up when the
        # first cut needs it (most steps need none).
        cuts = functools.partial((run.qp or self._cut_qp).rows, y0, dtau, start=start, warm_start=run.warm,
                                 pinned=self.pinned, centre=centre)
        free = None
        if (self.smoothing is None or self.smoothing.of == "correction") and (
                not run.boxed or bool(self._in_box(run, y0, start).all())):
            base = y0  # the terms-only QP's solution is y0 itself: no solve
        else:
            cuts = cuts()
            free = cuts.terms_only()
            run.warm, base = cuts.warm, free.y
        return cuts, free, base, time.perf_counter() - t0

    def _discrete_step(self, run, ctx, kin, q, h, y0, recovering, passing, start, cuts, free, base_levels,
                       base_ahead, solve_s, any_passing, maybe_recovering):
        """h(z_{k+1}) ≥ (1 − αΔτ) h(z_k) on the Euler iterate, by cutting planes from z + vΔτ.

        The first linearisation is at the terms-only iterate (``base_levels``: it, its h and its exact
        minimum); a step whose iterate already meets the target needs no cut.

        A recovering chunk (finite-time recovery; h < 0 at this or an earlier active step, not passing
        through) is held where the flow will take it: its prediction of the final chunk after the step,
        P(y) = z + (1 − τ)/Δτ · (y − z), has every waypoint at the margin, m(P(y)) ≥ margin at every recovering
        step (``base_ahead``: m of the terms-only iterate's prediction), its rows linearised at P(y) in the
        barriers' distance form (:meth:`_recovery_row`). The iterate moves Δτ/(1 − τ) of the way to that
        prediction, so it still climbs out within the remaining steps, and at the last step P(y) = y: the
        returned chunk is held at the margin at every waypoint. A chunk safe throughout keeps the paper's
        soft-min chain h(z₁) ≥ (1 − αΔτ)^K h(z_{τ_s}).
        Held on the iterate instead (its worst waypoint climbing linearly, m_k + (margin − m_k)/K_left), the
        noise left at τ_s (in y, unlike in P(y)) put the iterates of chunks the flow ends safe deep inside the
        barrier: the cuts pushed them out, the flow's prediction carried the push into the returned chunk,
        which ended further out than needed (QArm at its wall: 8 % of the chunks the unfiltered flow ends safe
        moved by more than 1 mm, 1.7 mm on average; now 2 %, 0.05 mm); and the exact minimum jumped between
        noisy waypoints, 3–7 cuts a step. Paced on h, the early targets are vacuous (a sphere's m ≥ −1 while
        the soft-min of a plan through it falls below −1: nothing moves until the last steps).
        """
        # ``any_passing``, ``all_recovering``: the uniform masks skip their selections (the same values);
        # ``maybe_recovering``: False when no chunk has been recovering (then no mask is read on the host).
        all_recovering = maybe_recovering and bool(recovering.all())
        any_recovering = all_recovering or (maybe_recovering and bool(recovering.any()))
        target = (1.0 - self.alpha * ctx.dtau) * h
        ahead = None  # a recovering chunk's prediction P(y) = shift + scale·y
        if base_ahead is not None and any_recovering:
            c = float(ctx.steps_left)  # (1 − τ)/Δτ, exactly 1 at the last step: P(y) = y
            scale = (torch.full_like(h, c) if all_recovering else torch.where(recovering, h.new_tensor(c), 1.0))
            scale = scale.view(-1, 1, 1)
            ahead = ((1.0 - scale) * q, scale)
            target = torch.full_like(h, self.margin) if all_recovering else torch.where(recovering, self.margin, target)
        if any_passing:
            target = torch.where(passing, -math.inf, target)
        if start is not None:
            # A from-state box keeps the chunk near the robot: the level that holding the state
            # keeps, h(hold), is always reachable, a higher one may not be — in the level the step
            # certifies: the soft-min, or for a recovering chunk the exact minimum (h(state) itself; the
            # soft-min's h(state) − ln(H)/κ let a recovering chunk end with waypoints inside the barrier).
            if run.h_hold is None:
                run.h_hold = self._timed_levels(run, start[:, None].expand_as(y0), kin)
            target = torch.minimum(target, torch.where(recovering, run.h_hold[1], run.h_hold[0]))
        y, soft_y, exact_y = base_levels
        if ahead is not None:
            exact_y = base_ahead if all_recovering else torch.where(recovering, base_ahead, exact_y)
        view = (lambda c: c) if ahead is None else (lambda c: torch.addcmul(ahead[0], ahead[1], c))

        def linearised(c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
            """Where the cuts linearise (the iterate, or its prediction where held), its values and gradients."""
            c = view(c)
            return self._off_critical_points(run, kin, c, q, *self._timed_waypoints(run, c, kin))

        level_y = exact_y if all_recovering else torch.where(recovering, exact_y, soft_y) if any_recovering else soft_y
        y_start, level_start = y, level_y
        result, at_y, aims, lifted, met, given = None, None, None, None, False, None
        for _ in range(self.sqp_iters):
            unmet = level_y < target
            if not bool(unmet.any()):
                met = True
                break
            if result is not None and bool((relaxed := result.status == RELAXED).any()) and bool(relaxed[unmet].all()):
                break  # every unmet sample's cut is incompatible with the box: more cuts won't help
            if at_y is None:  # the Jacobian and the cuts' aim only once a cut is needed
                at_y = linearised(y)
                # Cuts aim a hair above the target: for a concave h the linearisation over-estimates
                # h, and the small lift absorbs that once the iterates are close.
                lifted = target + 1e-7 * (1 + (torch.where(passing, 0.0, target) if any_passing else target).abs())
            if aims is None and any_recovering:  # the target in each barrier's distance form (B, m, 1)
                aims = self._aims(run, lifted)
            # Keep every linearisation, so a soft-min that switches waypoints between iterates keeps the
            # earlier ones satisfied.
            a, b = self._cut_row(at_y, lifted, aims, recovering, all_recovering)
            if ahead is not None:  # aᵀP(y') ≥ b in y': (scale·a)ᵀy' ≥ b − aᵀshift
                a, b = a * ahead[1], b - (a * ahead[0]).flatten(1).sum(1)
            if any_passing:  # the row 0 ≥ −1 (always met) for the samples passing through
                a, b = a * (~passing)[:, None, None], torch.where(passing, -1.0, b)
            t0 = time.perf_counter()
            if not isinstance(cuts, CutRows):  # the first cut of the step
                cuts = cuts()
            cuts.add(a, b)
            if any_recovering and self.waypoint_rows and run.cuts >= self.sqp_iters // 2:
                given = self._waypoint_rows(cuts, at_y, aims, recovering, ahead, passing if any_passing else None,
                                            given)
            if run.qp is None and len(cuts) == 1 and not self.pinned:
                result = project_halfspace(y0, a, b)  # one row, no terms: the closed form eq_qp_sol
            else:
                result = cuts.solve()
                run.warm = cuts.warm
            solve_s += time.perf_counter() - t0
            run.cuts += 1
            y = result.y
            at_y = linearised(y)  # the new iterate's level, and its row if a cut follows
            level_y, exact_y = self._level(at_y[1], recovering, all_recovering)
        if result is None:  # no cut was needed: the terms-only solve, or y0 unmoved (eq_qp_sol with μ = 0)
            result = free if free is not None else QPResult(y0, run.zero, run.optimal, run.zero, 0)
        elif not run.boxed:  # the cuts' overshoot (a box's bounds would not hold along the pull-back)
            y, level_y, exact_y = self._pull_back(run, kin, y_start, level_start, y, level_y, exact_y, target,
                                                  recovering, ahead)
        if ctx.robot_state is not None and not met and bool((level_y < target).any()):
            y, level_y = self._brake(run, y, level_y, target, ctx.robot_state.to(y), kin, recovering)
            exact_y = None
        if ctx.step == ctx.num_steps - 1:
            y = self._brake_final(run, y, ctx.robot_state, kin, exact_y)
        return result, y, run.zero if met else torch.relu(target - level_y), solve_s

    def _off_critical_points(self, run: _Run, kin: Kinematics, c: torch.Tensor, q: torch.Tensor, hs: torch.Tensor,
                             gs: torch.Tensor, shift: float = 1e-3) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The linearisation point c with its values ``hs`` and gradients ``gs``, where a waypoint sits on a critical
        point of a barrier (its gradient below 1e-6 of the chunk's largest: a sphere's centre, where the flow may take
        a waypoint) moved ``shift`` of the way towards the step's start z. There no direction is defined: rounding
        leaves ∇h = 2(p − c) at 1e-14, the distance form's √(h + r²) is rounding noise, and a cut asks moves of
        (t − h)/‖∇h‖ that threw the waypoint far off the path; moved, it leaves the obstacle the way it came in
        (for a convex distance every linearisation under-estimates it, so the cut stays conservative)."""
        norms = gs.norm(dim=-1)  # (B, m, H)
        critical = (norms < 1e-6 * norms.amax(-1, keepdim=True)).any(1)  # (B, H)
        if not bool(critical.any()):
            return c, hs, gs
        c = torch.where(critical[..., None], torch.lerp(c, q, shift), c)
        moved_hs, moved_gs = self._timed_waypoints(run, c, kin)
        keep = critical[:, None]
        return c, torch.where(keep, moved_hs, hs), torch.where(keep[..., None], moved_gs, gs)

    def _pull_back(self, run, kin, y_start, level_start, y, level_y, exact_y, target, recovering, ahead, grid=8):
        """A step whose cuts overshot — its level rose past the target by more than the target asked of it, as a
        cut linearised deep inside a curved barrier does (h = ‖p − c‖² − r² has the small gradient 2(p − c) there, so
        the cut asks moves of (t − h)/‖∇h‖ ≫ r) — takes the least correction y_start + s(y − y_start),
        s ∈ {1/grid, …, 1}, whose exact level still meets the target (the certificate is the same; the cuts only
        ever add rows, so they never take an overshoot back). Returns y, its level and its exact minimum (None
        where a chunk was pulled back: the last step's check evaluates it)."""
        over, need = level_y - target, target - level_start
        trigger = (over > need) & (need > 0) & torch.isfinite(target)
        if not bool(trigger.any()):
            return y, level_y, exact_y
        k = grid + 1  # candidates a chunk, t = 1, 1 − 1/grid, …, 0
        held = recovering.repeat_interleave(k)
        if ahead is None:
            level = lambda c: self._certified_level(run, c, kin, held)  # noqa: E731
        else:  # held chunks are judged on their prediction P(y)
            shift, scale = (a.repeat_interleave(k, 0) for a in ahead)
            level = lambda c: self._certified_level(run, torch.addcmul(shift, scale, c), kin, held)  # noqa: E731
        cand, levels = self._along(y, y_start, level, grid)
        inner = levels[:, 1:grid] >= target[:, None]  # 0 < t < 1 (t = 0 is y_start, below the target)
        take = trigger & inner.any(1)
        if not bool(take.any()):
            return y, level_y, exact_y
        pick = grid - 1 - inner.flip(1).long().argmax(1)  # the smallest t that meets the target
        rows = torch.arange(y.shape[0], device=y.device)
        run.pulled = run.pulled + take.long()
        return (torch.where(take[:, None, None], cand[rows, pick], y),
                torch.where(take, levels[rows, pick], level_y), None)

    def _waypoint_rows(self, cuts, at_y, aims, recovering, ahead, passing, given):
        """Add rows for the ``waypoint_rows`` lowest waypoints of a recovering chunk below the target, each its own
        condition g_ij + φ_j'(h_ij)∇h_ijᵀ(y'_i − y_i) ≥ 0 in the distance form (:meth:`_recovery_row`'s margins g): the
        soft-min row lifts about one waypoint a cut when many lie at different depths, these lift them together.
        A waypoint gets one such row a step (``given`` (B, m·H), returned updated): for a wall or a convex distance
        on a point robot the row is exact or conservative, and a repeated one would make the rows' dual singular."""
        y, hs, gs = at_y
        phis, slopes = zip(*(bar.distance(h) for bar, h in zip(self.barriers, hs.unbind(1), strict=True)), strict=True)
        g = (torch.stack(phis, 1) - aims).flatten(1)  # (B, m·H)
        if given is None:
            given = torch.zeros_like(g, dtype=torch.bool)
        slope = torch.stack(slopes, 1).flatten(1)
        B, H = y.shape[:2]
        worst, index = torch.topk(g.masked_fill(given, math.inf), min(self.waypoint_rows, g.shape[1]), dim=1,
                                  largest=False)
        # the lowest waypoints, not only those below the target: a new row takes over the lift the soft-min rows
        # gave the others, and those just above the target then fall below it
        need = (worst[:, :1] < 0) & recovering[:, None] & torch.isfinite(worst)
        if passing is not None:
            need &= ~passing[:, None]
        grads = gs.flatten(1, 2)  # (B, m·H, n)
        rows = torch.arange(B, device=y.device)
        given = given.clone()
        for r in range(index.shape[1]):
            if not bool(need[:, r].any()):
                break
            i = index[:, r]
            given[rows, i] |= need[:, r]
            a = torch.zeros_like(y)
            a[rows, i % H] = slope[rows, i, None] * grads[rows, i]
            a = a * need[:, r, None, None]
            b = torch.where(need[:, r], (a * y).flatten(1).sum(1) - worst[:, r], -1.0)
            if ahead is not None:  # aᵀP(y') ≥ b in y'
                a, b = a * ahead[1], b - (a * ahead[0]).flatten(1).sum(1)
            cuts.add(a, b)
        return given

    def _aims(self, run: _Run, lifted: torch.Tensor) -> torch.Tensor:
        """``lifted`` in each barrier's distance form (B, m, 1); a run's constant target (the margin) once."""
        if run.aims is None or not torch.equal(run.aims[0], lifted):
            run.aims = lifted, torch.stack([bar.distance(lifted)[0] for bar in self.barriers], -1).unsqueeze(-1)
        return run.aims[1]

    def _cut_row(self, at_y: tuple[torch.Tensor, torch.Tensor, torch.Tensor], lifted: torch.Tensor,
                 aims: torch.Tensor | None, recovering: torch.Tensor,
                 all_recovering: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """The cutting plane aᵀy' ≥ b at the iterate y (``at_y``: y, its per-waypoint values and gradients) that asks
        its level for ``lifted``: the soft-min h linearised (``eq_log_exp``, ``eq_log_exp_deriv``), or for
        ``recovering`` chunks :meth:`_recovery_row` (``aims``: ``lifted`` in each barrier's distance form)."""
        y, hs, gs = at_y
        if all_recovering:
            return self._recovery_row(hs, gs, y, aims)
        h_y, g_y = chunk_barrier_by_barrier(hs, gs, self.kappa)
        a, b = g_y, lifted - h_y + (g_y * y).flatten(1).sum(1)
        if aims is not None:  # some chunks recover
            a_r, b_r = self._recovery_row(hs, gs, y, aims)
            a, b = torch.where(recovering[:, None, None], a_r, a), torch.where(recovering, b_r, b)
        return a, b

    def _recovery_row(self, hs: torch.Tensor, gs: torch.Tensor, y: torch.Tensor,
                      aims: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A recovering chunk's cut: every waypoint's h_ij ≥ t, i.e. every margin g_ij = φ_j(h_ij) − φ_j(t) ≥ 0
        in barrier j's distance form φ_j (:meth:`Barrier.distance`: increasing, the same sets; ``aims`` (B, m, 1):
        φ_j(t)), linearised as min g + aᵀ(y' − y) ≥ 0 with a the soft-min's gradient of g (``eq_log_exp_deriv``:
        Σ_j λ_ij φ_j'(h_ij) ∇h_ij with weights λ = softmax(−κg)).

        In h itself a squared-distance barrier's gradient 2(p − c) vanishes towards the obstacle's centre, where
        a plan through it lies at h ≈ −r² over a whole stretch: the soft-min spreads over that stretch, its
        gradient points mostly along the plan, and the cut asks steps of (t − h)/‖∇h‖ ≫ r: the waypoints
        slide apart along the plan, which tears at the centre. The distance form's gradient keeps there the
        scale ∇h has at the boundary (φ'(0) = 1, so κ keeps its meaning) and points across the plan: the plan
        detours as a whole.
        """
        phis, slopes = zip(*(bar.distance(h) for bar, h in zip(self.barriers, hs.unbind(1), strict=True)), strict=True)
        g = torch.stack(phis, 1) - aims  # (B, m, H), barrier after barrier as hs and gs
        flat = g.flatten(1)
        weights = torch.softmax(flat * -self.kappa, dim=1).view_as(g) * torch.stack(slopes, 1)
        a = (weights.unsqueeze(-1) * gs).sum(1)
        return a, (a * y).flatten(1).sum(1) - flat.amin(1)

    def _exact_min(self, run: _Run, q: torch.Tensor, kin: Kinematics) -> torch.Tensor:
        """The exact minimum over waypoints and barriers (B,): what the executed chunk must keep ≥ 0."""
        t0 = time.perf_counter()
        out = self._values(q, kin).amin(1)
        run.kin_s += time.perf_counter() - t0
        return out

    def _brake_final(self, run: _Run, y: torch.Tensor, state: torch.Tensor | None, kin: Kinematics,
                     exact: torch.Tensor | None = None) -> torch.Tensor:
        """The returned chunk itself, checked at every waypoint (``exact``: its exact minimum, when known): where it
        is unsafe although the robot's state is safe (the soft-min target h(hold) is below 0 when the state is
        closer to the zone than ln(H)/κ), slow it down towards holding the state until every waypoint is safe
        (holding is)."""
        run.exact_last = self._exact_min(run, y, kin) if exact is None else exact
        unsafe = run.exact_last < 0
        if state is None or not bool(unsafe.any()):  # the state's level only where a waypoint is unsafe
            return y
        state = state.to(y)
        bad = unsafe & (self._exact_min(run, state[:, None], kin) >= 0)
        if not bool(bad.any()):
            return y
        cand, exact, pick = self._slow_down(y, state, lambda c: self._exact_min(run, c, kin),
                                            lambda v: torch.zeros_like(v[:, 0]))
        pick = torch.where(bad, pick, torch.zeros_like(pick))
        run.braked = run.braked + (pick > 0).long()
        rows = torch.arange(y.shape[0])
        run.exact_last = exact[rows, pick]
        return cand[rows, pick]

    @staticmethod
    def _slow_down(y, state, value, need, grid: int = 8):
        """Candidates y(t) = hold + t(y − hold) for t = 1, 1 − 1/grid, …, 0, their values (B, grid + 1) and per
        sample the index of the largest t whose value meets ``need(values)`` (B,) (t = 0, holding, when none does)."""
        cand, values = CBFFM._along(y, state[:, None].expand_as(y), value, grid)
        ok = values >= need(values)[:, None]
        ok[:, -1] = True
        return cand, values, ok.long().argmax(1)

    @staticmethod
    def _along(y, anchor, value, grid: int = 8):
        """Candidates anchor + t(y − anchor), t = 1, 1 − 1/grid, …, 0 (B, grid + 1, H, n), and ``value`` of each
        (B, grid + 1), in one evaluation of all of them."""
        B = y.shape[0]
        t = torch.linspace(1.0, 0.0, grid + 1, dtype=y.dtype, device=y.device)
        cand = anchor[:, None] + t.view(1, -1, 1, 1) * (y - anchor)[:, None]
        return cand, value(cand.reshape(B * (grid + 1), *y.shape[1:])).view(B, grid + 1)

    def _in_box(self, run: _Run, y: torch.Tensor, start: torch.Tensor | None) -> torch.Tensor:
        """Per chunk (B,): whether its finite-difference velocities (from the state when anchored) are in the box
        (a step that bounds the iterate by the box)."""
        lo, hi = (b.to(y) for b in run.box_steps)
        steps = torch.diff(y if start is None else torch.cat([start[:, None], y], 1), dim=1)
        return ((steps >= lo) & (steps <= hi)).flatten(1).all(1)

    def _brake(self, run: _Run, y: torch.Tensor, level_y: torch.Tensor, target: torch.Tensor, state: torch.Tensor,
               kin: Kinematics, recovering: torch.Tensor, grid: int = 8) -> tuple[torch.Tensor, torch.Tensor]:
        """Where the cuts leave the target unmet, slow the chunk down towards holding the robot's
        state: y(t) = hold + t(y − hold) with the largest t ∈ {0, 1/grid, …, 1} whose exact level
        (h, or the exact minimum where ``recovering``) meets min(target, level(hold)). Holding is in
        every box that contains 0 and is safe whenever the state is, so a chunk from a safe state
        always ends certified (counted as ``cbf_braked``)."""
        per_candidate = recovering.repeat_interleave(grid + 1)
        level = lambda c: self._certified_level(run, c, kin, per_candidate)  # noqa: E731
        cand, h_cand, pick = self._slow_down(y, state, level, lambda h_t: torch.minimum(target, h_t[:, -1]), grid)
        unmet = level_y < target
        pick = torch.where(unmet, pick, torch.zeros_like(pick))
        run.braked = run.braked + (pick > 0).long()
        rows = torch.arange(y.shape[0])
        return cand[rows, pick], h_cand[rows, pick]

    def _solve(self, run, y0, a, b, dtau, start, centre):
        """One barrier row: closed form (``eq_qp_sol``) or the QP; several rows: the QP."""
        t0 = time.perf_counter()
        if run.qp is None and a.dim() == 3:
            result = project_halfspace(y0, a, b)
        else:
            qp = run.qp or self._cut_qp
            result = qp.solve(y0, a, b, dtau, start=start, warm_start=run.warm, centre=centre)
            run.warm = result.warm_start()
        return result, time.perf_counter() - t0

    def on_sample_end(self, ctx: StepContext) -> None:
        run = self._run(ctx)
        kin = self._kin(ctx)
        end = run.end
        if end is not None and torch.equal(end[0], ctx.z) and torch.equal(end[0].signbit(), ctx.z.signbit()):
            h_end, min_h_end = end[1:]  # the final chunk is the one the last step evaluated (bit for bit)
        else:
            h_end, min_h_end = self._levels(self._values(ctx.action_space.to_physical(ctx.z).to(torch.float64), kin))
        self._settle(run, ctx, kin, None)
        tau_s = run.first_active * ctx.dtau
        start_level = run.h_start - run.decay * tau_s
        k_active = run.active_steps
        ctx.trace.summary.update(
            {
                "h_start": run.h_start,
                "h_tau_s": run.h_tau_s if run.h_tau_s is not None else h_end,
                "h_end": h_end,
                "min_h_end": min_h_end,
                "decay_M": run.decay,
                "theorem3_bound": start_level * math.exp(-self.alpha * (1.0 - tau_s)),
                "discrete_bound": start_level * (1.0 - self.alpha * ctx.dtau) ** k_active
                if self.alpha * ctx.dtau < 1
                else torch.full_like(h_end, float("nan")),
                "cbf_relaxed_steps": run.relaxed,
                "cbf_singular_steps": run.singular,
                "cbf_braked_steps": run.braked,
                "cbf_pulled_steps": run.pulled,
                "cbf_unmet_steps": run.unmet,
                "cbf_certified": torch.zeros_like(h_end, dtype=torch.bool) if run.exact_last is None
                else min_h_end >= 0,
                "cbf_condition": self.condition,
                "cbf_tau_s_effective": tau_s,
            }
        )

    def __repr__(self) -> str:
        return (
            f"CBFFM(barriers={self.barriers}, alpha={self.alpha}, kappa={self.kappa}, tau_s={self.tau_s}, "
            f"condition={self.condition!r}, terms={[t for t in (self.smoothing, self.box) if t]})"
        )


@dataclass
class _Run:
    """Per-sample state of one sampling run, kept in ``ctx.scratch``: the callback itself stays shareable."""

    first_active: int  # the first step with τ ≥ τ_s
    box_steps: tuple[torch.Tensor, torch.Tensor] | None  # per-waypoint step limits of the box
    zero: torch.Tensor  # (B,) float64 zeros on the chunks' device
    inactive: torch.Tensor = None  # (B,) False: the trace's ``active`` of the steps before τ_s
    pending: list[torch.Tensor] = field(default_factory=list)  # the iterates before τ_s (policy space)
    h_start: torch.Tensor | None = None  # h of the noise (B,)
    h_tau_s: torch.Tensor | None = None
    decay: torch.Tensor = None  # empirical worst-case decay rate M of h before τ_s (Theorem 3)
    relaxed: torch.Tensor = None  # (B,) counts of the active steps whose QP relaxed its barrier row,
    singular: torch.Tensor = None  # ... whose ∇h vanished (Corollary 1),
    unmet: torch.Tensor = None  # ... whose target stayed unmet (discrete condition),
    braked: torch.Tensor = None  # ... that were slowed down towards holding the state
    pulled: torch.Tensor = None  # (B,) steps whose overshooting correction was pulled back (:meth:`CBFFM._pull_back`)
    optimal: torch.Tensor = None  # (B,) OPTIMAL: the status of a step that needed no solve
    h_hold: tuple[torch.Tensor, torch.Tensor] | None = None  # soft-min and exact level of the chunk holding the state
    aims: tuple[torch.Tensor, torch.Tensor] | None = None  # the last cut target and its distance forms (B, m, 1)
    exact_last: torch.Tensor | None = None  # exact min over waypoints and barriers of the returned chunk
    end: tuple[torch.Tensor, ...] | None = None  # z + vΔτ at the last step, its h and its exact minimum (B,)
    recovering: torch.Tensor = None  # (B,) chunks held on their prediction at the margin (discrete condition)
    held: bool = False  # whether every chunk is recovering
    ever_recovering: bool = False  # whether any chunk is
    active_steps: int = 0
    warm: tuple | None = None  # the QP's last active set
    qp: ChunkQP | None = None  # this step's QP: with the box at the last step, without it before
    boxed: bool = False  # whether this step bounds the iterate by the box
    kin_s: float = 0.0  # this step's time in barrier evaluations
    cuts: int = 0  # this step's cutting planes (discrete condition)

    def __post_init__(self) -> None:
        self.decay = self.zero
        self.inactive = self.recovering = torch.zeros_like(self.zero, dtype=torch.bool)  # both replaced, never written
        # the counters and the status of a step that solved nothing (OPTIMAL is 0): separate rows of one allocation,
        # each replaced, never written in place
        self.relaxed, self.singular, self.unmet, self.braked, self.pulled, self.optimal = torch.zeros(
            6, *self.zero.shape, dtype=torch.long, device=self.zero.device).unbind(0)

    def settle(self, seq: torch.Tensor, active: bool, trace: SampleTrace, dtau: float) -> None:
        """h of the iterates z_0 … z_{k_s − 1} before τ_s, then of z_{k_s} at τ_s if ``active`` (``seq``: (k_s + 1, B),
        else (k_s, B)): h_start, each inactive step's trace ``h`` and M = max(0, max_k −(h_k − h_{k−1})/Δτ)
        (Theorem 3; computed as max(0, min_k (h_k − h_{k−1}) / −Δτ), the same values)."""
        levels = seq.unbind(0)
        for k in range(len(levels) - active):
            trace.steps[k]["h"] = levels[k]
        self.h_start, self.h_tau_s, self.pending = levels[0], levels[-1] if active else None, []
        if len(levels) > 1:
            self.decay = torch.relu(torch.diff(seq, dim=0).amin(0) / -dtau)


def _finite_number(x: object) -> bool:
    """A finite real scalar: Python, NumPy or a one-element tensor (not a bool)."""
    if isinstance(x, torch.Tensor):
        return x.numel() == 1 and not x.dtype.is_complex and x.dtype != torch.bool and bool(torch.isfinite(x))
    return isinstance(x, numbers.Real) and not isinstance(x, bool | np.bool_) and math.isfinite(x)


def _split_terms(terms: Sequence[Smoothing | VelocityBox]) -> tuple[Smoothing | None, VelocityBox | None]:
    smoothing = box = None
    for i, term in enumerate(terms):
        if isinstance(term, Smoothing):
            if smoothing is not None:
                raise ValueError("CBFFM(terms=...): at most one Smoothing term")
            smoothing = term
        elif isinstance(term, VelocityBox):
            if box is not None:
                raise ValueError("CBFFM(terms=...): at most one VelocityBox term")
            box = term
        else:
            raise ValueError(f"CBFFM(terms[{i}]): expected Smoothing or VelocityBox, got {type(term).__name__}")
    if smoothing and box and not math.isclose(smoothing.dt, box.dt):
        raise ValueError(f"CBFFM(terms=...): Smoothing.dt={smoothing.dt} and VelocityBox.dt={box.dt} must agree")
    return smoothing, box
