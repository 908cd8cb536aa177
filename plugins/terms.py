"""QP terms of ``eq_fm_cbf_const``: chunk smoothing and a velocity box.

Both use the robot's control period ``dt`` (= 1/fps) in the finite-difference matrix D
(``eq_joint_ang``), not the denoising step Δτ.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch


def _positive(value: float, name: str, owner: str) -> float:
    if not isinstance(value, int | float) or isinstance(value, bool) or not value > 0 or value == float("inf"):
        raise ValueError(f"{owner}({name}={value!r}): must be a finite number > 0")
    return float(value)


@dataclass(frozen=True)
class Smoothing:
    """Smoothing cost with weight λ on the next iterate y = z + (v + δ)Δτ.

    ``of="correction"`` (default): ``λ‖D(y − y0)‖²`` with y0 = z + vΔτ — the correction is
    spread smoothly along the chunk (a detour, not a dent at one waypoint) and an inactive
    barrier leaves the policy's chunk exactly as it is. With ``anchor`` (default) D starts at
    the current state, where the correction is zero (its first row is δ₀/dt): a detour ramps up
    from where the robot is instead of shifting the whole chunk, first waypoint included, out
    of the servos' reach (no effect on ``of="chunk"``). ``of="chunk"``: the paper's ``λ‖D y‖²``
    (``eq_fm_cbf_const``), which also low-passes the policy's own motion at every active step.
    ``of="prediction"``: the same on the flow's prediction of the final chunk,
    ``½‖x̂₁' − x̂₁‖² + λ‖D x̂₁'‖²`` with x̂₁ = z + (1 − τ)(v + δ). The chunk form weighs its smoothing
    2λΔτ² against the correction, so its last step — which sets the returned chunk, the flow jumping
    onto its prediction there — filters by (I + 2λΔτ²DᵀD)⁻¹: for one λ, 256× weaker at 256 steps
    than at 16. This form filters the prediction by (I + 2λDᵀD)⁻¹ at every step count (λ = λ_chunk Δτ²
    gives the chunk form's strength at Δτ). Box-free only.
    """

    weight: float
    dt: float
    of: str = "correction"
    anchor: bool = True

    kind = "term"

    def __post_init__(self) -> None:
        if not isinstance(self.weight, int | float) or not self.weight >= 0:
            raise ValueError(f"Smoothing(weight={self.weight!r}): must be a number >= 0")
        _positive(self.dt, "dt", "Smoothing")
        if self.of not in ("correction", "chunk", "prediction"):
            raise ValueError(f"Smoothing(of={self.of!r}): expected 'correction', 'chunk' or 'prediction'")
        if not isinstance(self.anchor, bool):
            raise ValueError(f"Smoothing(anchor={self.anchor!r}): expected true or false")


@dataclass(frozen=True)
class VelocityBox:
    """Constraint ``vmin ≤ D y ≤ vmax`` per joint (scalars or one value per joint).

    With ``from_state=True`` the first waypoint's velocity from the robot's current joint
    state (``robot_state`` passed to ``Sampler.sample``) is bounded too, so a chunk cannot
    start with a jump; the box can then be incompatible with the barrier (see CBFFM).

    CBF-FM applies the box at the last denoising step, whose iterate is the chunk it returns (the
    paper's aim: the velocities of z(τ = 1)); the steps before it use the same QP without the box.
    The iterates before are mostly noise, not motions: boxing them clipped the noise toward the
    robot state, and the flow, denoising from there, returned chunks that held the state (SO-101,
    from-state 250°/s: the arm never left its home pose).
    """

    vmin: float | Sequence[float]
    vmax: float | Sequence[float]
    dt: float
    from_state: bool = False

    kind = "term"

    def __post_init__(self) -> None:
        _positive(self.dt, "dt", "VelocityBox")
        lo = torch.as_tensor(self.vmin, dtype=torch.float64).flatten()
        hi = torch.as_tensor(self.vmax, dtype=torch.float64).flatten()
        if not (torch.isfinite(lo).all() and torch.isfinite(hi).all()):
            raise ValueError(f"VelocityBox(vmin={self.vmin!r}, vmax={self.vmax!r}): bounds must be finite")
        if lo.numel() != hi.numel() and 1 not in (lo.numel(), hi.numel()):
            raise ValueError(f"VelocityBox: vmin has {lo.numel()} values, vmax {hi.numel()}")
        if (lo > hi).any():
            raise ValueError(f"VelocityBox(vmin={self.vmin!r}, vmax={self.vmax!r}): need vmin <= vmax")

    def bounds(self, n: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-joint ``(vmin, vmax)`` tensors of length n."""
        lo = torch.as_tensor(self.vmin, dtype=torch.float64).flatten()
        hi = torch.as_tensor(self.vmax, dtype=torch.float64).flatten()
        for name, t in (("vmin", lo), ("vmax", hi)):
            if t.numel() not in (1, n):
                raise ValueError(f"VelocityBox({name}=...): expected 1 or {n} values (one per joint), got {t.numel()}")
        return lo.expand(n).clone(), hi.expand(n).clone()
