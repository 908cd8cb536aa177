"""End-to-end CBF: the post-hoc filter ``eq_end2end_filter`` on each executed action."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from barrierflow.flow.queue import ActionQueue
from barrierflow.kinematics import Kinematics
from barrierflow.plugins.aggregate import chunk_barrier
from barrierflow.plugins.barriers.base import Barrier


class E2ECBF:
    """Post-hoc end-to-end CBF filter on each executed action (``eq_end2end_filter``).

    ``q_s = argmin ‖q* − q_d‖²  s.t.  ∇h(q)·(q* − q)/Δt ≥ −α h(q)``, in closed form,
    applied to the next desired action ``q_d`` given the current state ``q``. Several
    barriers are combined with the same LSE soft-min as CBF-FM (κ). For a barrier affine in
    q (a wall on a point robot) the filtered next state satisfies
    h(q_s) ≥ (1 − αΔt) h(q) exactly, so it stays safe when αΔt ≤ 1 and h(q) ≥ 0.
    """

    kind = "filter"

    def __init__(
        self,
        barriers: Barrier | Sequence[Barrier],
        kinematics: Kinematics,
        alpha: float,
        dt: float,
        kappa: float = 50.0,
    ) -> None:
        self.barriers = [barriers] if isinstance(barriers, Barrier) else list(barriers)
        if not self.barriers:
            raise ValueError("E2ECBF(barriers=[]): at least one barrier is required")
        for name, value in (("alpha", alpha), ("dt", dt), ("kappa", kappa)):
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"E2ECBF({name}={value!r}): must be a finite number > 0")
        self.kinematics = kinematics
        self.alpha, self.dt, self.kappa = float(alpha), float(dt), float(kappa)

    def filter(self, q_desired: torch.Tensor, q_current: torch.Tensor) -> torch.Tensor:
        """Safe next action(s) (…, n) for desired (…, n) from the current state (…, n)."""
        if q_desired.shape != q_current.shape:
            raise ValueError(
                f"q_desired {tuple(q_desired.shape)} and q_current {tuple(q_current.shape)} must match"
            )
        for name, x in (("q_desired", q_desired), ("q_current", q_current)):
            if not bool(torch.isfinite(x).all()):
                raise ValueError(f"{name}: contains NaN or inf")
        lead = q_desired.shape[:-1]
        qd = q_desired.reshape(-1, 1, q_desired.shape[-1]).to(torch.float64)
        q = q_current.reshape(-1, 1, q_current.shape[-1]).to(torch.float64)
        hs, gs = zip(*(bar.evaluate(q, self.kinematics) for bar in self.barriers), strict=True)
        h, g = chunk_barrier(torch.stack(hs, -1), torch.stack(gs, -2), self.kappa)
        g = g[:, 0]
        gap = -self.alpha * h * self.dt - (g * (qd[:, 0] - q[:, 0])).sum(-1)
        norm2 = (g * g).sum(-1)
        mu = torch.where(norm2 > 1e-12, torch.relu(gap) / norm2.clamp_min(1e-12), torch.zeros_like(gap))
        q_safe = qd[:, 0] + mu.unsqueeze(-1) * g
        return q_safe.reshape(*lead, -1).to(q_desired.dtype)


class FilteredActionQueue(ActionQueue):
    """An action queue whose every popped action passes through an :class:`E2ECBF`.

    Push a chunk of physical actions (H, n) with :meth:`extend`; :meth:`pop` returns the next
    action filtered against the robot's current state.
    """

    def __init__(self, safety_filter: E2ECBF) -> None:
        super().__init__(safety_filter)
