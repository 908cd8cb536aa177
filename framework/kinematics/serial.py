"""Analytic forward kinematics and position Jacobians of one serial chain, batched in pure torch.

The chain from a root body to a frame (site or body) of a MuJoCo model is precomputed once as
fixed homogeneous transforms ``F_k`` between consecutive joints, each joint frame placed at the
joint's anchor with its axis along local z. A joint's motion ``M_k(θ)`` is then affine in
``(sin θ, cos θ, θ)`` (a rotation about z for hinges, a shift along z for slides), so every
``F_k M_k(θ_k)`` comes from one batched ``baddbmm`` against precomputed bases, and the joint
frames ``W_k = Π_{i≤k} F_i M_i(θ_i)`` are a running product of 3×4 blocks (one ``bmm`` a joint,
stored transposed, the frame's point carried as a fifth column of the last joint's block). The
Jacobian columns are ``z_k × (p − o_k)`` for hinges and ``z_k`` for slides (``z_k``, ``o_k``: the
third and fourth columns of ``W_k``). No data-dependent control flow, hence no host syncs.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch

_HINGE, _SLIDE = int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE)


def _translation(v: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3, 3] = v
    return out


def _pose(pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """Homogeneous transform of a MuJoCo (pos, quat w-x-y-z) pair."""
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.asarray(quat, dtype=np.float64))
    out = _translation(pos)
    out[:3, :3] = rot.reshape(3, 3)
    return out


def frame_body_and_offset(model: mujoco.MjModel, frame: str) -> tuple[int, np.ndarray] | None:
    """The body a site or body named ``frame`` is attached to and its position there (sites first)."""
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, frame)
    if site >= 0:
        return int(model.site_bodyid[site]), np.array(model.site_pos[site], dtype=np.float64)
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, frame)
    return (body, np.zeros(3)) if body >= 0 else None


@dataclass(frozen=True)
class _Constants:
    """The chain's precomputed tensors in one dtype / device."""

    const: torch.Tensor  # (m, 1, 20): the θ-independent part of [F_k M_k(θ) | F_k M_k(θ) x_k]ᵀ, flattened
    bases: torch.Tensor  # (m, 3, 20): its sin θ, cos θ and θ coefficients
    point: torch.Tensor  # (3,): the frame's position when the chain has no joint
    slide: torch.Tensor  # (m, 1) bool: slide joints


class SerialChain:
    """Position ``p(θ)`` and ``∂p/∂θ`` of one frame for ``θ`` of shape ``(N, m)`` in radians / metres.

    ``joints`` names the ``m`` hinge or slide joints between ``root_body`` and the frame, root
    first: the order of ``θ``'s columns. Positions are in the root body's frame.
    """

    def __init__(self, model: mujoco.MjModel, frame: str, root_body: int = 0) -> None:
        found = frame_body_and_offset(model, frame)
        if found is None:
            raise ValueError(f"frame={frame!r}: no site or body of that name in the model")
        body, offset = found
        path: list[int] = []
        while body != root_body:
            if body == 0:
                root = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, root_body)
                raise ValueError(f"frame={frame!r}: not attached below the root body {root!r}")
            path.append(body)
            body = int(model.body_parentid[body])
        names: list[str] = []
        fixed: list[np.ndarray] = []
        kinds: list[int] = []
        pending = np.eye(4)  # transform from the last joint's frame (or the root) accumulated so far
        for b in reversed(path):
            pending = pending @ _pose(model.body_pos[b], model.body_quat[b])
            for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
                name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
                kind = int(model.jnt_type[j])
                if kind not in (_HINGE, _SLIDE):
                    raise ValueError(
                        f"joint {name!r} on the path to frame {frame!r} is a {mujoco.mjtJoint(kind).name}: "
                        "only hinge and slide joints are supported"
                    )
                z_to_axis = np.zeros(4)
                mujoco.mju_quatZ2Vec(z_to_axis, np.array(model.jnt_axis[j], dtype=np.float64))
                joint_frame = _pose(model.jnt_pos[j], z_to_axis)  # origin at the anchor, z along the axis
                fixed.append(pending @ joint_frame)
                kinds.append(kind)
                names.append(name)
                pending = np.linalg.inv(joint_frame)
        self.frame = frame
        self.joints: tuple[str, ...] = tuple(names)
        point = pending @ np.append(offset, 1.0)  # in the last joint's frame (the root's without joints)
        m = len(names)
        const, bases = np.zeros((m, 4, 5)), np.zeros((m, 3, 4, 5))
        e_z = np.zeros((4, 4))
        e_z[0, 1], e_z[1, 0] = -1.0, 1.0  # K = [e_z]×, so Rot_z(θ) = I + K² + sin θ K − cos θ K²
        shift = np.zeros((4, 4))
        shift[2, 3] = 1.0  # Shift_z(θ) = I + θ S
        for k, (f, kind) in enumerate(zip(fixed, kinds, strict=True)):
            x_k = point if k == m - 1 else np.zeros(4)  # 5th column: W_m x = p (homogeneous x)
            aug = np.concatenate([np.eye(4), x_k[:, None]], axis=1)
            if kind == _HINGE:
                const[k] = f @ (np.eye(4) + e_z @ e_z) @ aug
                bases[k, 0], bases[k, 1] = f @ e_z @ aug, -f @ e_z @ e_z @ aug
            else:
                const[k] = f @ aug
                bases[k, 2] = f @ shift @ aug
        const, bases = const.swapaxes(-1, -2), bases.swapaxes(-1, -2)  # transposed: rows z_k, o_k, p contiguous
        self._arrays = (const.reshape(m, 1, 20), bases.reshape(m, 3, 20), point[:3])
        self._slide = np.array([kind == _SLIDE for kind in kinds], dtype=bool).reshape(m, 1)
        self._has_slide = _SLIDE in kinds
        self._by_dtype: dict[tuple[torch.dtype, torch.device], _Constants] = {}

    def _constants(self, like: torch.Tensor) -> _Constants:
        key = (like.dtype, like.device)
        if key not in self._by_dtype:
            with torch.inference_mode(False):  # normal tensors: usable under autograd and inference mode alike
                self._by_dtype[key] = _Constants(
                    *(torch.as_tensor(a, dtype=like.dtype, device=like.device) for a in self._arrays),
                    slide=torch.as_tensor(self._slide, device=like.device),
                )
        return self._by_dtype[key]

    def _local(self, theta: torch.Tensor, c: _Constants) -> tuple[torch.Tensor, ...]:
        """Per-joint ``[F_k M_k(θ_k) | ·]ᵀ``, each ``(N, 5, 4)``: one ``baddbmm`` against the bases."""
        t = theta.t()
        coef = torch.stack((t.sin(), t.cos(), t), dim=-1)  # (m, N, 3)
        return torch.baddbmm(c.const, coef, c.bases).view(*t.shape, 5, 4).unbind(0)

    def _check(self, theta: torch.Tensor) -> None:
        if theta.dim() != 2 or theta.shape[1] != len(self.joints):
            raise ValueError(
                f"theta: expected shape (N, {len(self.joints)}) for joints {list(self.joints)}, "
                f"got {tuple(theta.shape)}"
            )

    def position(self, theta: torch.Tensor) -> torch.Tensor:
        """Frame position in the root frame, shape ``(N, 3)``."""
        self._check(theta)
        c = self._constants(theta)
        if not self.joints:
            return c.point.expand(theta.shape[0], 3)
        first, *rest = self._local(theta, c)
        w = first[..., :3]  # W_kᵀ, (N, 5, 3)
        for local in rest:
            w = torch.bmm(local, w[:, :4])
        return w[:, 4]

    def position_and_jacobian(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Position ``(N, 3)`` and ``∂p/∂θ`` of shape ``(N, 3, m)``."""
        self._check(theta)
        c = self._constants(theta)
        if not self.joints:
            return c.point.expand(theta.shape[0], 3), theta.new_zeros(theta.shape[0], 3, 0)
        first, *rest = self._local(theta, c)
        frames = [first[..., :3]]  # W_kᵀ as (N, 5, 3): rows x_k, y_k, axis z_k, anchor o_k, and p in the last
        for local in rest:
            frames.append(torch.bmm(local, frames[-1][:, :4]))
        w = torch.stack(frames, dim=1)  # (N, m, 5, 3)
        z, p = w[:, :, 2], w[:, -1, 4]
        cols = torch.linalg.cross(z, p.unsqueeze(1) - w[:, :, 3], dim=-1)  # (N, m, 3)
        if self._has_slide:
            cols = torch.where(c.slide, z, cols)
        return p, cols.transpose(1, 2)
