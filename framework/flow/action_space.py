"""Policy space ↔ physical space: a per-dimension affine map plus padding.

Policies work in normalised (and for π0 padded) action space; barriers live in physical
units. ``physical = policy[..., :dim] * scale + shift``; dimensions beyond ``dim`` are
padding the robot never sees. Velocities and corrections transform by the chain rule.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch

#: the bounds each range mode of LeRobot's normaliser maps onto [-1, 1]
RANGE_KEYS = {"MIN_MAX": ("min", "max"), "QUANTILES": ("q01", "q99"), "QUANTILE10": ("q10", "q90")}


class ActionSpace:
    """Affine map between a policy's ``(…, policy_dim)`` space and ``(…, dim)`` physical units."""

    def __init__(
        self,
        scale: Sequence[float] | torch.Tensor,
        shift: Sequence[float] | torch.Tensor | None = None,
        policy_dim: int | None = None,
    ) -> None:
        scale = torch.as_tensor(scale, dtype=torch.float64).flatten()
        shift = torch.zeros_like(scale) if shift is None else torch.as_tensor(shift, dtype=torch.float64).flatten()
        if scale.numel() == 0:
            raise ValueError("scale: expected at least one dimension")
        if shift.shape != scale.shape:
            raise ValueError(f"shift: expected {scale.numel()} values like scale, got {shift.numel()}")
        if not torch.isfinite(scale).all() or (scale == 0).any():
            raise ValueError(f"scale: every entry must be finite and non-zero, got {scale.tolist()}")
        if not torch.isfinite(shift).all():
            raise ValueError("shift: every entry must be finite")
        self.dim = scale.numel()
        self.policy_dim = self.dim if policy_dim is None else int(policy_dim)
        if self.policy_dim < self.dim:
            raise ValueError(f"policy_dim={policy_dim}: must be >= the physical dim {self.dim}")
        self.scale = scale
        self.shift = shift
        self.is_identity = bool((scale == 1).all() and (shift == 0).all()) and self.policy_dim == self.dim
        self._cache: dict[tuple[torch.dtype, torch.device], tuple[torch.Tensor, torch.Tensor]] = {}

    @classmethod
    def identity(cls, dim: int) -> ActionSpace:
        """Policy space is physical space."""
        return cls(torch.ones(dim))

    @classmethod
    def from_stats(
        cls,
        mode: Any,
        stats: Mapping[str, Sequence[float] | torch.Tensor],
        policy_dim: int | None = None,
        eps: float = 1e-8,
    ) -> ActionSpace:
        """The inverse of LeRobot's normalisation ``mode`` (a ``NormalizationMode`` or its name:
        IDENTITY, MEAN_STD, MIN_MAX, QUANTILES, QUANTILE10) with stats ``stats``, through the one
        :func:`inverse_affine` every policy uses; ``eps`` is the normaliser's zero-range value.

        Args:
            mode: the normalisation mode.
            stats: per-dimension stats (``mean``/``std``, ``min``/``max``, ``q01``/``q99``, ...).
            policy_dim: the policy's (padded) action width; None: the stats' width.
            eps: what LeRobot's normaliser divides by where a range is zero.

        Returns:
            The ActionSpace with ``physical = normalised · scale + shift``.
        """
        if _mode_name(mode) == "IDENTITY":
            if "mean" not in stats:
                raise ValueError(f"stats: mode IDENTITY needs key 'mean' (for the width), got {sorted(stats)}")
            width = torch.as_tensor(stats["mean"]).numel()
            return cls(torch.ones(width, dtype=torch.float64), policy_dim=policy_dim)
        return cls(*inverse_affine(stats, mode, eps, "action", std_eps=eps), policy_dim)  # LeRobot: std + eps

    def _cast(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        key = (like.dtype, like.device)
        if key not in self._cache:
            with torch.inference_mode(False):  # normal tensors: usable under autograd and inference mode alike
                self._cache[key] = (self.scale.to(like), self.shift.to(like))
        return self._cache[key]

    def _check(self, x: torch.Tensor, name: str) -> None:
        if x.shape[-1] != self.policy_dim:
            raise ValueError(
                f"{name}: expected last dimension {self.policy_dim} (policy space), got {tuple(x.shape)}"
            )

    def to_physical(self, z: torch.Tensor) -> torch.Tensor:
        """Policy-space chunk ``z`` (…, policy_dim) → physical units (…, dim), padding dropped."""
        self._check(z, "z")
        if self.is_identity:
            return z
        scale, shift = self._cast(z)
        return z[..., : self.dim] * scale + shift

    def velocity_to_physical(self, v: torch.Tensor) -> torch.Tensor:
        """Policy-space velocity or correction → physical units (chain rule: scale only)."""
        self._check(v, "v")
        return v if self.is_identity else v[..., : self.dim] * self._cast(v)[0]

    def velocity_from_physical(self, dq: torch.Tensor) -> torch.Tensor:
        """Physical velocity/correction → policy space, zero on padding dimensions."""
        return dq if self.is_identity else _pad(dq / self._cast(dq)[0], self.policy_dim)

    def from_physical(self, q: torch.Tensor) -> torch.Tensor:
        """Physical chunk ``q`` (…, dim) → policy space (…, policy_dim), padding filled with zeros."""
        scale, shift = self._cast(q)
        return _pad((q - shift) / scale, self.policy_dim)

    def __repr__(self) -> str:
        return f"ActionSpace(dim={self.dim}, policy_dim={self.policy_dim})"


def _pad(x: torch.Tensor, width: int) -> torch.Tensor:
    pad = width - x.shape[-1]
    return torch.cat([x, x.new_zeros(*x.shape[:-1], pad)], dim=-1) if pad else x


def _mode_name(mode: Any) -> str:
    return str(getattr(mode, "value", mode)).upper()


def inverse_affine(
    stats: Mapping[str, Any], mode: Any, eps: float, name: str, std_eps: float = 0.0
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(scale, shift)`` with ``x = normalised · scale + shift``: the inverse of LeRobot's
    normalisation ``mode`` (a ``NormalizationMode`` or its name) of feature ``name``.

    MEAN_STD: ``std`` (+ ``std_eps`` where the normaliser divides by std + eps) and ``mean``; the
    range modes (:data:`RANGE_KEYS`) map [lo, hi] onto [−1, 1] with LeRobot's zero-range rule
    (a zero range divides by ``eps``).

    Args:
        stats: the feature's stats, each of shape (n,).
        mode: MEAN_STD, MIN_MAX, QUANTILES or QUANTILE10.
        eps: the normaliser's zero-range value.
        name: the feature, for error messages.
        std_eps: added to ``std`` (LeRobot's normaliser divides actions and state alike by std + eps).

    Returns:
        ``(scale, shift)``, float64 tensors of shape (n,).
    """
    key = _mode_name(mode)

    def get(stat: str) -> torch.Tensor:
        if stat not in stats:
            raise ValueError(f"{name} stats: mode {key} needs {stat!r}, got {sorted(stats)}")
        return torch.as_tensor(stats[stat], dtype=torch.float64).flatten()

    if key == "MEAN_STD":
        return get("std") + std_eps, get("mean")
    if key not in RANGE_KEYS:
        raise ValueError(f"mode={key!r}: expected IDENTITY, MEAN_STD or one of {sorted(RANGE_KEYS)}")
    lo, hi = (get(k) for k in RANGE_KEYS[key])
    denom = torch.where(hi == lo, torch.full_like(lo, eps), hi - lo)
    return denom / 2, lo + denom / 2  # (z + 1) / 2 · denom + lo
