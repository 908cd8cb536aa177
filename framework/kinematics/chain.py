"""Serial-chain kinematics from the same MJCF file the simulator loads (analytic, pure torch)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import mujoco
import torch

from barrierflow.kinematics.base import Kinematics
from barrierflow.kinematics.serial import SerialChain, frame_body_and_offset

_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
_MOVING = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))


def _subtree(model: mujoco.MjModel, root: int) -> list[int]:
    """Bodies strictly below ``root``."""
    below = []
    for b in range(1, model.nbody):
        a = b
        while a not in (0, root):
            a = int(model.body_parentid[a])
        if a == root and b != root:
            below.append(b)
    return below


def load_mjcf(path: str | Path) -> mujoco.MjModel:
    """The MuJoCo model of the MJCF file ``path``; errors name the file."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"path={str(path)!r}: no such MJCF file")
    try:
        return mujoco.MjModel.from_xml_path(str(path))
    except ValueError as err:  # MuJoCo's parse errors: say which file
        raise ValueError(f"path={str(path)!r}: not a loadable MJCF model: {' '.join(str(err).split())}") from None


class ChainKinematics(Kinematics):
    """Positions and linear Jacobians of robot frames (sites or bodies) of an MJCF model.

    ``joints`` lists, for every action dimension in order, the chain joint it drives or
    ``None`` for a dimension that moves no frame (a gripper). Units are declared: with
    ``units="deg"`` the action is in degrees, converted before the kinematics and through the
    chain rule after. Positions are in the chain root's frame (the world when
    ``root_body`` is None). Evaluated by :class:`~barrierflow.kinematics.serial.SerialChain`.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        frames: str | Sequence[str],
        joints: Sequence[str | None] | None = None,
        units: str = "rad",
        root_body: str | None = None,
    ) -> None:
        if units not in _UNITS:
            raise ValueError(f"units={units!r}: expected one of {sorted(_UNITS)}")
        frames = (frames,) if isinstance(frames, str) else tuple(frames)
        if not frames:
            raise ValueError("frame: at least one frame name is required")
        root = 0 if root_body is None else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, root_body)
        if root < 0:
            raise ValueError(f"root_body={root_body!r}: no body of that name in the model")
        bodies = _subtree(model, root)
        known = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in (root, *bodies)}
        known |= {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, s)
                  for s in range(model.nsite) if int(model.site_bodyid[s]) in (root, *bodies)}
        known.discard(None)
        for name in frames:
            found = frame_body_and_offset(model, name)
            if name not in known or found is None:
                raise ValueError(f"frame={name!r}: not in the model; known frames: {sorted(known)}")
        chain_joints = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
            for j in range(model.njnt)
            if int(model.jnt_bodyid[j]) in bodies and int(model.jnt_type[j]) in _MOVING
        ]
        joints = list(chain_joints) if joints is None else list(joints)
        named = [j for j in joints if j is not None]
        unknown = sorted(set(named) - set(chain_joints))
        if unknown:
            raise ValueError(f"joints: {unknown} are not joints of the chain {chain_joints}")
        if len(set(named)) != len(named):
            raise ValueError(f"joints: duplicate names in {joints}")
        self.frames = frames
        self.units = units
        self.joints = tuple(joints)
        self.dof = len(joints)
        self._scale = _UNITS[units]
        self._serial = {name: SerialChain(model, name, root) for name in frames}
        self._columns: dict[str, list[int]] = {}
        for name, serial in self._serial.items():
            missing = [j for j in serial.joints if j not in named]
            if missing:
                raise ValueError(
                    f"joints: frame {name!r} depends on joints {missing} that no action dimension drives"
                )
            self._columns[name] = [joints.index(j) for j in serial.joints]
        self._by_dtype: dict[tuple[str, torch.dtype, torch.device], tuple[torch.Tensor, torch.Tensor]] = {}

    @classmethod
    def from_mjcf(
        cls,
        path: str | Path,
        frame: str | Sequence[str],
        joints: Sequence[str | None] | None = None,
        units: str = "rad",
        root_body: str | None = None,
    ) -> ChainKinematics:
        """Load ``path`` with MuJoCo (includes and assets resolve as in the simulator)."""
        return cls(load_mjcf(path), frame, joints=joints, units=units, root_body=root_body)

    def _selection(self, frame: str, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Column index of each chain joint in ``q`` and the ``(m, dof)`` map of chain columns to
        action columns (scaled by the unit's chain rule)."""
        key = (frame, q.dtype, q.device)
        if key not in self._by_dtype:
            columns = self._columns[frame]
            with torch.inference_mode(False):  # normal tensors: usable under autograd and inference mode alike
                index = torch.tensor(columns, dtype=torch.long, device=q.device)
                to_action = torch.zeros(len(columns), self.dof, dtype=q.dtype, device=q.device)
                to_action[torch.arange(len(columns)), index] = self._scale
            self._by_dtype[key] = (index, to_action)
        return self._by_dtype[key]

    def _theta(self, q: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
        self.check_q(q)
        theta = q.reshape(-1, self.dof).index_select(1, index)
        return theta * self._scale if self._scale != 1.0 else theta

    def position(self, q: torch.Tensor, frame: str | None = None) -> torch.Tensor:
        frame = self.resolve_frame(frame)
        index, _ = self._selection(frame, q)
        return self._serial[frame].position(self._theta(q, index)).reshape(*q.shape[:-1], 3)

    def position_and_jacobian(
        self, q: torch.Tensor, frame: str | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        frame = self.resolve_frame(frame)
        index, to_action = self._selection(frame, q)
        p, jac = self._serial[frame].position_and_jacobian(self._theta(q, index))
        return p.reshape(*q.shape[:-1], 3), (jac @ to_action).reshape(*q.shape[:-1], 3, self.dof)

    def __repr__(self) -> str:
        return f"ChainKinematics(frames={list(self.frames)}, joints={list(self.joints)}, units={self.units!r})"
