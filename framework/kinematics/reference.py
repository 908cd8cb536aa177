"""The reference serial-chain kinematics through pytorch-kinematics: what tests and ``bench kinematics``
compare the analytic :class:`~barrierflow.kinematics.ChainKinematics` against."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import mujoco
import pytorch_kinematics as pk
import pytorch_kinematics.transforms as tf
import torch
from pytorch_kinematics import frame as pk_frame

from barrierflow.kinematics import _pk_compat
from barrierflow.kinematics.base import Kinematics
from barrierflow.kinematics.chain import load_mjcf

_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}


def _chain_from_model(model: mujoco.MjModel, root_body: str | None) -> pk.Chain:
    """Build a pytorch-kinematics chain rooted at ``root_body`` (default: the world body)."""
    root = model.body(0 if root_body is None else root_body)
    for j in range(model.njnt):
        if model.jnt_pos[j].any():
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
            raise ValueError(
                f"joint {name!r} has pos != 0, which pytorch-kinematics 0.10 parses wrongly: "
                "move the offset into the body's pos"
            )
    root_frame = pk_frame.Frame(
        root.name,
        link=pk_frame.Link(root.name, offset=tf.Transform3d(rot=root.quat, pos=root.pos)),
        joint=pk_frame.Joint(),
    )
    _pk_compat.build_chain_recurse(model, root_frame, root)
    return pk.Chain(root_frame)


class PytorchKinematicsChain(Kinematics):
    """Positions and linear Jacobians of robot frames (sites or bodies) of an MJCF model, by pytorch-kinematics.

    ``joints`` lists, for every action dimension in order, the chain joint it drives or
    ``None`` for a dimension that moves no frame (a gripper). Units are declared: with
    ``units="deg"`` the action is in degrees, converted before the kinematics and through the
    chain rule after. Positions are in the chain root's frame (the world when
    ``root_body`` is None).
    """

    def __init__(
        self,
        chain: pk.Chain,
        frames: Sequence[str],
        joints: Sequence[str | None] | None = None,
        units: str = "rad",
    ) -> None:
        if units not in _UNITS:
            raise ValueError(f"units={units!r}: expected one of {sorted(_UNITS)}")
        frames = (frames,) if isinstance(frames, str) else tuple(frames)
        if not frames:
            raise ValueError("frame: at least one frame name is required")
        known = set(chain.get_frame_names(exclude_fixed=False))
        for name in frames:
            if name not in known:
                raise ValueError(f"frame={name!r}: not in the model; known frames: {sorted(known)}")
        self.frames = frames
        self.units = units
        self._scale = _UNITS[units]
        self._serial = {name: pk.SerialChain(chain, name) for name in frames}
        chain_joints = chain.get_joint_parameter_names()
        joints = list(chain_joints) if joints is None else list(joints)
        named = [j for j in joints if j is not None]
        unknown = sorted(set(named) - set(chain_joints))
        if unknown:
            raise ValueError(f"joints: {unknown} are not joints of the chain {chain_joints}")
        if len(set(named)) != len(named):
            raise ValueError(f"joints: duplicate names in {joints}")
        self.joints = tuple(joints)
        self.dof = len(joints)
        self._columns: dict[str, list[int]] = {}
        for name, serial in self._serial.items():
            needed = serial.get_joint_parameter_names()
            missing = [j for j in needed if j not in named]
            if missing:
                raise ValueError(
                    f"joints: frame {name!r} depends on joints {missing} that no action dimension drives"
                )
            self._columns[name] = [joints.index(j) for j in needed]
        self._by_dtype: dict[tuple[torch.dtype, torch.device], dict[str, pk.SerialChain]] = {}

    @classmethod
    def from_mjcf(
        cls,
        path: str | Path,
        frame: str | Sequence[str],
        joints: Sequence[str | None] | None = None,
        units: str = "rad",
        root_body: str | None = None,
    ) -> PytorchKinematicsChain:
        """Load ``path`` with MuJoCo (includes and assets resolve as in the simulator)."""
        return cls(_chain_from_model(load_mjcf(path), root_body), frame, joints=joints, units=units)

    def _chains(self, q: torch.Tensor) -> dict[str, pk.SerialChain]:
        key = (q.dtype, q.device)
        if key not in self._by_dtype:
            with torch.inference_mode(False):  # normal tensors: usable under autograd and inference mode alike
                self._by_dtype[key] = {
                    n: s.to(dtype=q.dtype, device=q.device) for n, s in self._serial.items()
                }
        return self._by_dtype[key]

    def _serial_q(self, q: torch.Tensor, frame: str) -> torch.Tensor:
        self.check_q(q)
        flat = q.reshape(-1, self.dof)
        return flat[:, self._columns[frame]] * self._scale

    def position(self, q: torch.Tensor, frame: str | None = None) -> torch.Tensor:
        frame = self.resolve_frame(frame)
        serial = self._chains(q)[frame]
        m = serial.forward_kinematics(self._serial_q(q, frame)).get_matrix()
        return m[:, :3, 3].reshape(*q.shape[:-1], 3)

    def position_and_jacobian(
        self, q: torch.Tensor, frame: str | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        frame = self.resolve_frame(frame)
        serial = self._chains(q)[frame]
        th = self._serial_q(q, frame)
        jac, m = serial.jacobian(th, ret_eef_pose=True)
        full = torch.zeros(th.shape[0], 3, self.dof, dtype=q.dtype, device=q.device)
        full[:, :, self._columns[frame]] = jac[:, :3, :] * self._scale
        pos = m[:, :3, 3] if m.dim() == 3 else m.get_matrix()[:, :3, 3]
        return pos.reshape(*q.shape[:-1], 3), full.reshape(*q.shape[:-1], 3, self.dof)

    def __repr__(self) -> str:
        return f"PytorchKinematicsChain(frames={list(self.frames)}, joints={list(self.joints)}, units={self.units!r})"
