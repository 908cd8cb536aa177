"""The barrier interface: per-waypoint h(q) and ∇_q h(q) for one robot frame."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import torch

from barrierflow.kinematics import Kinematics, PointKinematics


def as_param(value: Sequence[float] | torch.Tensor | float, name: str, owner: str) -> torch.Tensor:
    """A float64 tensor of a barrier parameter, rejecting NaN/inf with a clear message."""
    t = torch.as_tensor(value, dtype=torch.float64)
    if not torch.isfinite(t).all():
        raise ValueError(f"{owner}({name}=...): values must be finite, got {t.tolist()}")
    return t


def per_waypoint(param: torch.Tensor, like: torch.Tensor, trailing: int) -> torch.Tensor:
    """Broadcast a static or per-waypoint parameter against ``like`` of shape ``(B, H, …)``.

    A parameter has ``trailing`` trailing dims (1 for a point, 0 for a scalar) and may carry
    a leading waypoint axis ``(H, …)`` or batch and waypoint axes ``(B, H, …)`` for
    obstacles that move over the chunk.
    """
    if param.dtype != like.dtype or param.device != like.device:
        param = param.to(like)
    lead = param.dim() - trailing
    if lead == 0:
        return param
    if lead == 1:
        if param.shape[0] != like.shape[1]:
            raise ValueError(
                f"a per-waypoint barrier parameter has {param.shape[0]} waypoints, the chunk has {like.shape[1]}"
            )
        return param
    if lead == 2 and param.shape[:2] in ((like.shape[0], like.shape[1]), (1, like.shape[1])):
        return param
    raise ValueError(
        f"barrier parameter of shape {tuple(param.shape)} does not fit a chunk of shape {tuple(like.shape[:2])}"
    )


def sum_last(x: torch.Tensor) -> torch.Tensor:
    """``x.sum(-1)`` as a matrix-vector product: torch's CPU reduction over a last axis of 2 or 3 costs
    ~10× as much on chunks of a few hundred waypoints, and the barriers evaluate every cut (the ones
    vector is made once per size, dtype and device)."""
    key = (x.shape[-1], x.dtype, x.device)
    ones = _ONES.get(key)
    if ones is None:
        with torch.inference_mode(False):  # a normal tensor: usable under autograd and inference mode alike
            ones = _ONES[key] = torch.ones(x.shape[-1], dtype=x.dtype, device=x.device)
    return x @ ones


_ONES: dict[tuple[int, torch.dtype, torch.device], torch.Tensor] = {}  # sum_last's ones vectors


class Barrier(ABC):
    """A control barrier h(q) ≥ 0 on the position of one kinematic frame.

    Subclasses implement :meth:`h_task`, the barrier and its gradient in task space; the
    chain rule through the frame Jacobian gives ∇_q h (``eq_wall_barrier``,
    ``eq_spherical_barrier``).
    """

    kind = "barrier"

    def __init__(self, frame: str | None = None) -> None:
        self.frame = frame

    @abstractmethod
    def h_task(self, p: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """For positions ``p`` (B, H, d): ``h`` (B, H) and ``∂h/∂p`` (B, H, d)."""

    def evaluate(self, q: torch.Tensor, kinematics: Kinematics) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-waypoint ``h`` (B, H) and ``∇_q h`` (B, H, n) for joint chunks ``q`` (B, H, n)."""
        if type(kinematics) is PointKinematics:  # p = q: the Jacobian is the identity, ∇_q h = ∂h/∂p
            return self.h_task(kinematics.position(q, self.frame))
        p, jac = kinematics.position_and_jacobian(q, self.frame)
        h, dh_dp = self.h_task(p)
        return h, torch.einsum("bhd,bhdn->bhn", dh_dp, jac)

    def _point(self, param: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """:func:`per_waypoint` of a point parameter for positions ``p`` (B, H, d); a static one (d,) as an (H, d) copy,
        kept while the parameter (and its version), H, dtype and device stay: broadcast along the waypoints instead
        of the last axis, a subtraction from the chunk costs 1.5–7× less (the same values)."""
        if param.dim() != 1 or param.requires_grad or param.is_inference() or p.dim() < 2:
            return per_waypoint(param, p, 1)
        key = (param._version, p.shape[-2], p.dtype, p.device)
        kept = self.__dict__.get("_kept_point")
        if kept is not None and kept[0] is param and kept[1] == key:
            return kept[2]
        with torch.inference_mode(False):  # a normal tensor: usable under autograd and inference mode alike
            dense = param.to(p).expand(p.shape[-2], -1).contiguous()
        self._kept_point = param, key, dense
        return dense

    def _centred(self) -> tuple[torch.Tensor, float] | None:
        """(c, offset) for a barrier h = Σ_axes t(p − c) − offset about a static centre c (d,), which
        :class:`Barriers` evaluates fused with others (:meth:`_centre_terms` gives t); None (the default): not."""
        return None

    def _centre_terms(self, diff: torch.Tensor, terms: torch.Tensor, grad: torch.Tensor | None) -> None:
        """For a :meth:`_centred` barrier: the terms t(p − c) of ``diff`` = p − c (B, H, d) into ``terms`` and, unless
        None, ∂h/∂p into ``grad`` (the arithmetic of :meth:`h_task`: the same values)."""
        raise NotImplementedError

    def h_value(self, p: torch.Tensor) -> torch.Tensor:
        """``h`` (B, H) alone for positions ``p`` (B, H, d); subclasses may skip the gradient."""
        return self.h_task(p)[0]

    def value(self, q: torch.Tensor, kinematics: Kinematics) -> torch.Tensor:
        """Per-waypoint ``h`` only (no Jacobian)."""
        return self.h_value(kinematics.position(q, self.frame))

    def distance(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The barrier's distance form φ(h) of values ``h`` and its slope dφ/dh (both of h's shape).

        φ is increasing with φ(0) = 0 and φ'(0) = 1, so {h ≥ t} = {φ(h) ≥ φ(t)} and φ ≈ h near the
        boundary (a soft-min's κ keeps its meaning), and its gradient φ'(h)∇h does not vanish inside the
        obstacle (CBF-FM linearises it for chunks that must climb out). The default is h itself, for
        barriers whose gradient has no such zero (a wall's is its unit normal)."""
        return h, torch.ones_like(h)


class Barriers:
    """Several barriers evaluated together, barrier after barrier: values (B, m, H) and gradients (B, m, H, n).

    When every barrier is :meth:`~Barrier._centred` (spheres, superellipses) on a point robot, one subtraction,
    one sum over the axes and one offset serve them all, written into blocks instead of stacked: the same values
    as barrier by barrier, with fewer operations (whose overhead dominates at a chunk's few hundred waypoints).
    """

    def __init__(self, barriers: Sequence[Barrier]) -> None:
        self.barriers = list(barriers)
        self._kept: tuple | None = None  # (centres as given, key, (m, H, d) centres, (m, 1) offsets)

    def values(self, q: torch.Tensor, kinematics: Kinematics) -> torch.Tensor:
        """Per-waypoint values (B, m, H) of chunks ``q`` (B, H, n)."""
        fused = self._fused(q, kinematics, grad=False)
        if fused is not None:
            return fused[0]
        if len(self.barriers) == 1:  # a view instead of a copy
            return self.barriers[0].value(q, kinematics).unsqueeze(1)
        return torch.stack([bar.value(q, kinematics) for bar in self.barriers], 1)

    def evaluate(self, q: torch.Tensor, kinematics: Kinematics) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-waypoint values (B, m, H) and gradients ∇_q h (B, m, H, n) of chunks ``q`` (B, H, n)."""
        fused = self._fused(q, kinematics, grad=True)
        if fused is not None:
            return fused
        hs, gs = zip(*(bar.evaluate(q, kinematics) for bar in self.barriers), strict=True)
        return torch.stack(hs, 1), torch.stack(gs, 1)

    def _fused(self, q: torch.Tensor, kinematics: Kinematics, grad: bool) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The fused evaluation, or None where it does not apply (then barrier by barrier)."""
        if type(kinematics) is not PointKinematics or q.dim() != 3 or q.requires_grad:
            return None
        kept = self._constants(q)
        if kept is None:
            return None
        for bar in self.barriers:
            kinematics.position(q, bar.frame)  # the frame's and the chunk's checks
        diff = q.unsqueeze(1) - kept[2]  # (B, m, H, d)
        terms = torch.empty_like(diff)
        g = torch.empty_like(diff) if grad else None
        for j, bar in enumerate(self.barriers):
            bar._centre_terms(diff[:, j], terms[:, j], None if g is None else g[:, j])
        return torch.sub(sum_last(terms), kept[3]), g

    def _constants(self, q: torch.Tensor) -> tuple | None:
        """The stacked centres (m, H, d) and offsets (m, 1), kept while the centres (and their versions), H, dtype
        and device stay; None unless every barrier is centred with a (d,) centre of q's dimension."""
        centred = [bar._centred() for bar in self.barriers]
        if any(c is None or c[0].dim() != 1 or c[0].shape[0] != q.shape[-1] or c[0].requires_grad
               or c[0].is_inference() for c in centred):
            return None
        centres = tuple(c[0] for c in centred)
        key = (tuple(c._version for c in centres), tuple(c[1] for c in centred), q.shape[1], q.dtype, q.device)
        kept = self._kept
        if kept is not None and kept[1] == key and all(a is b for a, b in zip(kept[0], centres, strict=True)):
            return kept
        with torch.inference_mode(False):  # normal tensors: usable under autograd and inference mode alike
            stacked = torch.stack([c.to(q).expand(q.shape[1], -1) for c in centres])
            offsets = torch.tensor([[c[1]] for c in centred], dtype=q.dtype, device=q.device)
        self._kept = centres, key, stacked, offsets
        return self._kept
