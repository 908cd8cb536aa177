"""Policy space ↔ physical space: a per-dimension affine map plus padding.

Policies work in normalised (and for π0 padded) action space; barriers live in physical
units. ``physical = policy[..., :dim] * scale + shift``; dimensions beyond ``dim`` are
padding the robot never sees. Velocities and corrections transform by the chain rule.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch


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
        cls, mode: str, stats: Mapping[str, Sequence[float] | torch.Tensor], policy_dim: int | None = None
    ) -> ActionSpace:
        """From LeRobot-style normalisation stats: ``MEAN_STD``, ``MIN_MAX`` or ``QUANTILES``.

        The maps invert LeRobot's normalisers: MEAN_STD ``x = z·std + mean``; MIN_MAX and
        QUANTILES map ``[-1, 1]`` onto ``[min, max]`` / ``[q01, q99]``.
        """
        def get(key: str) -> torch.Tensor:
            if key not in stats:
                raise ValueError(f"stats: mode {mode} needs key {key!r}, got {sorted(stats)}")
            return torch.as_tensor(stats[key], dtype=torch.float64).flatten()

        mode = mode.upper()
        if mode == "IDENTITY":
            return cls(torch.ones_like(get("mean")), policy_dim=policy_dim)
        if mode == "MEAN_STD":
            return cls(get("std"), get("mean"), policy_dim)
        if mode in ("MIN_MAX", "QUANTILES"):
            lo, hi = (get("min"), get("max")) if mode == "MIN_MAX" else (get("q01"), get("q99"))
            return cls((hi - lo) / 2, (hi + lo) / 2, policy_dim)
        raise ValueError(f"mode={mode!r}: expected IDENTITY, MEAN_STD, MIN_MAX or QUANTILES")

    def _cast(self, like: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        key = (like.dtype, like.device)
        if key not in self._cache:
            self._cache[key] = (self.scale.to(like), self.shift.to(like))
        return self._cache[key]

    def _check(self, x: torch.Tensor, name: str) -> None:
        if x.shape[-1] != self.policy_dim:
            raise ValueError(
                f"{name}: expected last dimension {self.policy_dim} (policy space), got {tuple(x.shape)}"
            )

    def to_physical(self, z: torch.Tensor) -> torch.Tensor:
        """Policy-space chunk → physical units (padding dropped)."""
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
        """Physical chunk → policy space (padding filled with zeros)."""
        scale, shift = self._cast(q)
        return _pad((q - shift) / scale, self.policy_dim)

    def __repr__(self) -> str:
        return f"ActionSpace(dim={self.dim}, policy_dim={self.policy_dim})"


def _pad(x: torch.Tensor, width: int) -> torch.Tensor:
    pad = width - x.shape[-1]
    return torch.cat([x, x.new_zeros(*x.shape[:-1], pad)], dim=-1) if pad else x
