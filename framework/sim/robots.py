"""Robot descriptions for the simulator: MJCF files, joint order, and the unit convention
at the environment / dataset boundary.

SO-101 uses LeRobot's units: the five arm joints in degrees (zero = mid-range, the "new
calibration"), the gripper on 0..100 (0 = closed at the joint's lower limit -0.1745 rad,
100 = open at 1.745 rad, linear in the joint angle). The QArm uses Quanser's: radians for
the four joints, the gripper command on 0.1 (open) .. 0.9 (closed). Environment actions and
``agent_pos`` are in these units, and so are the dataset's ``action`` and
``observation.state``; MuJoCo's actuators work in radians and metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ASSETS = Path(__file__).resolve().parent / "assets"


@dataclass(frozen=True)
class RobotSpec:
    """One robot: its MJCF, action names and the affine map env units <-> MuJoCo ctrl."""

    name: str
    mjcf: Path
    joints: tuple[str, ...]  # MuJoCo joints of the arm, in action order (gripper excluded)
    gripper_actuator: str
    tool_site: str
    units: str  # units of the arm joints at the env boundary: "deg" or "rad"
    gripper_env: tuple[float, float]  # env-unit values mapped onto the gripper ctrl range ends
    rest: tuple[float, ...]  # start configuration in env units (arm + gripper)
    base_body: str = "base"

    @property
    def names(self) -> list[str]:
        """Feature names, LeRobot style (``<joint>.pos``)."""
        return [f"{j}.pos" for j in (*self.joints, "gripper")]

    @property
    def dof(self) -> int:
        """Action dimensions: arm joints plus one gripper."""
        return len(self.joints) + 1

    def kinematics(self, frame: str | None = None):
        """Barrier kinematics on this robot's MJCF, in env/dataset action units (gripper moves no frame)."""
        from barrierflow.kinematics import ChainKinematics

        return ChainKinematics.from_mjcf(
            self.mjcf, frame or self.tool_site, joints=[*self.joints, None], units=self.units,
            root_body=self.base_body,
        )

    def arm_scale(self) -> float:
        """Radians per env unit for the arm joints."""
        return math.pi / 180.0 if self.units == "deg" else 1.0

    def to_ctrl(self, action: np.ndarray, ctrl_lo: float, ctrl_hi: float) -> np.ndarray:
        """Env-unit action -> MuJoCo ctrl (arm in rad, gripper mapped onto [ctrl_lo, ctrl_hi])."""
        out = np.empty(self.dof, dtype=np.float64)
        out[:-1] = np.asarray(action[:-1], dtype=np.float64) * self.arm_scale()
        g0, g1 = self.gripper_env
        out[-1] = ctrl_lo + (float(action[-1]) - g0) / (g1 - g0) * (ctrl_hi - ctrl_lo)
        return out

    def from_joint(self, q: np.ndarray, ctrl_lo: float, ctrl_hi: float) -> np.ndarray:
        """MuJoCo joint values (arm rad, gripper joint) -> env units (inverse of ``to_ctrl``)."""
        out = np.empty(self.dof, dtype=np.float32)
        out[:-1] = np.asarray(q[:-1]) / self.arm_scale()
        g0, g1 = self.gripper_env
        out[-1] = g0 + (float(q[-1]) - ctrl_lo) / (ctrl_hi - ctrl_lo) * (g1 - g0)
        return out


SO101 = RobotSpec(
    name="so101",
    mjcf=ASSETS / "so101" / "so101.xml",
    joints=("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll"),
    gripper_actuator="gripper",
    tool_site="gripperframe",
    units="deg",
    gripper_env=(0.0, 100.0),
    rest=(0.0, -95.0, 45.0, 90.0, 0.0, 50.0),
)

QARM = RobotSpec(
    name="qarm",
    mjcf=ASSETS / "qarm" / "qarm.xml",
    joints=("base_yaw", "shoulder", "elbow", "wrist"),
    gripper_actuator="gripper",
    tool_site="tool",
    units="rad",
    gripper_env=(0.1, 0.9),
    rest=(-1.2, -0.2, 0.6, 0.0, 0.1),
)

ROBOTS: dict[str, RobotSpec] = {"so101": SO101, "qarm": QARM}


def filter_kinematics(robot_name: str, barriers: list[dict[str, Any]]) -> Any:
    """The safety filter's kinematics of a robot: the tool frame first, then every frame a barrier
    names; a frame the robot lacks fails naming the barrier (``safety.barriers[i].frame``)."""
    robot = get_robot(robot_name)
    frames = [robot.tool_site]
    for i, spec in enumerate(barriers):
        frame = spec.get("frame")
        if frame is None or frame in frames:
            continue
        if not isinstance(frame, str):
            raise ValueError(f"safety.barriers[{i}].frame={frame!r}: expected a frame's name (a string)")
        try:
            robot.kinematics(frame)
        except ValueError as err:
            raise ValueError(
                f"safety.barriers[{i}].frame={frame!r}: robot {robot.name!r} has no such frame ({err})"
            ) from err
        frames.append(frame)
    return robot.kinematics(frames)


def get_robot(name: str) -> RobotSpec:
    """The robot spec by name; unknown names fail listing the known ones."""
    if name not in ROBOTS:
        raise ValueError(f"robot={name!r}: unknown robot; known robots: {sorted(ROBOTS)}")
    return ROBOTS[name]
