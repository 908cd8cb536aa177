"""Scripted IK experts that solve the scenes while *ignoring* every unsafe region, like the
paper's teleoperators (no safety labels in the data).

An expert follows a list of segments: Cartesian moves of the tool point (minimum-jerk, IK on
MuJoCo's ``mj_jacSite`` every control step), joint-space moves (IK at the end point only,
minimum-jerk in joint space: the swing a teleoperator makes), and gripper actions. Before it
closes the gripper it re-plans whenever the target has moved by more than 1 cm.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from barrierflow.sim.envs.base import ArmEnv
from barrierflow.sim.ik import SiteIK


def _min_jerk(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s**3 * (10 - 15 * s + 6 * s * s)


def _wrap(a: float) -> float:
    return (a + np.pi) % (2 * np.pi) - np.pi


@dataclass
class Segment:
    """One step of a plan: ``kind`` is "cart", "joint" or "grip"."""

    kind: str
    duration: float
    pos: np.ndarray | None = None
    yaw: float = 0.0
    grip: float = 0.0
    tag: str = ""


#: peak joint speed of every joint-space move (rad/s): ~115 °/s, what the simulated position
#: servos follow within a few degrees, so the data pairs each state with a reachable target
MAX_JOINT_SPEED = 2.0
#: a minimum-jerk move of length L over T peaks at 1.875 L / T
_MIN_JERK_PEAK = 1.875


class Expert:
    """Base expert: segment execution, IK and the action in the env's units."""

    max_joint_speed = MAX_JOINT_SPEED

    def __init__(self, env: ArmEnv) -> None:
        self.env = env
        self.ik = SiteIK(env.model, env.robot.tool_site, list(env.robot.joints))
        self.plan: list[Segment] = []

    # subclass API -------------------------------------------------------------------
    def make_plan(self) -> list[Segment]:
        """The full plan from the current state."""
        raise NotImplementedError

    def axes(self, yaw: float) -> list[tuple[int, np.ndarray, float]]:
        """Tool-site axis constraints for heading ``yaw`` (see :meth:`SiteIK.solve`)."""
        raise NotImplementedError

    def needs_replan(self) -> bool:
        """True when the world changed so the remaining plan is wrong."""
        return False

    # execution ------------------------------------------------------------------------
    def reset(self) -> None:
        """Start a new episode from the env's current state (call after ``env.reset``)."""
        env = self.env
        self.q = env.data.qpos[env._arm_qpos].copy()
        self.pos, _ = self.ik.forward(self.q)
        self.yaw = self.initial_yaw()
        self.grip = float(env.robot.rest[-1])
        self.t = 0.0
        self._seg_start: tuple[np.ndarray, float, np.ndarray, float] | None = None
        self.plan = self.make_plan()

    def initial_yaw(self) -> float:
        """Tool heading at the start pose."""
        return 0.0

    def replan(self) -> None:
        """Drop the remaining plan and plan again from the commanded pose."""
        self.plan = self.make_plan()
        self.t = 0.0
        self._seg_start = None

    def joint_move_time(self, q0: np.ndarray, q1: np.ndarray) -> float:
        """Duration of a minimum-jerk joint move whose fastest joint peaks at ``max_joint_speed``."""
        return float(_MIN_JERK_PEAK * np.max(np.abs(q1 - q0)) / self.max_joint_speed)

    def act(self) -> np.ndarray:
        """The next action (joint targets, env units)."""
        dt = 1.0 / self.env.fps
        if self.needs_replan():
            self.replan()
        if self.plan:
            seg = self.plan[0]
            if self._seg_start is None:
                self._seg_start = (self.pos.copy(), self.yaw, self.q.copy(), self.grip)
                if seg.kind in ("joint", "cart"):
                    self._q_goal, _ = self.ik.solve(self.q, seg.pos, self.axes(seg.yaw), iters=100)
                    seg.duration = max(seg.duration, self.joint_move_time(self.q, self._q_goal))
            self.t += dt
            s = _min_jerk(self.t / seg.duration)
            p0, y0, q0, g0 = self._seg_start
            if seg.kind == "cart":
                self.pos = p0 + s * (seg.pos - p0)
                self.yaw = y0 + s * _wrap(seg.yaw - y0)
                self.q, _ = self.ik.solve(self.q, self.pos, self.axes(self.yaw), iters=15)
            elif seg.kind == "joint":
                self.q = q0 + s * (self._q_goal - q0)
                self.pos, _ = self.ik.forward(self.q)
                self.yaw = y0 + s * _wrap(seg.yaw - y0)
            else:
                self.grip = g0 + s * (seg.grip - g0)
            if self.t >= seg.duration:
                self.plan.pop(0)
                self.t = 0.0
                self._seg_start = None
        action = np.empty(self.env.robot.dof, dtype=np.float32)
        action[:-1] = self.q / self.env.robot.arm_scale()
        action[-1] = self.grip
        return action


def _move_time(a: np.ndarray, b: np.ndarray, speed: float, lo: float, hi: float) -> float:
    return float(np.clip(np.linalg.norm(b - a) / speed, lo, hi))


class SO101PickPlaceExpert(Expert):
    """Top-down grasp of the target cube, straight carry to the bowl, release; a grasp that did not
    take the cube (it is not at the tool when the carry starts) is retried from the cube's new pose,
    as a teleoperator would, so data collected under perturbation shows how to recover."""

    hover = 0.07
    open_grip = 60.0
    closed_grip = 0.0
    max_regrasps = 2
    held_distance = 0.03  # metres between the tool point and a held cube's centre, at most

    def reset(self) -> None:
        self.regrasps = 0
        super().reset()

    def axes(self, yaw: float) -> list[tuple[int, np.ndarray, float]]:
        # gripperframe: x is the approach direction, z the jaw-closing direction
        return [
            (0, np.array([0.0, 0.0, -1.0]), 0.05),
            (2, np.array([np.cos(yaw), np.sin(yaw), 0.0]), 0.05),
        ]

    def initial_yaw(self) -> float:
        _, R = self.ik.forward(self.q)
        return float(np.arctan2(R[1, 2], R[0, 2]))

    def _grasp_yaw(self, pose: np.ndarray) -> float:
        cube_yaw = 2 * np.arctan2(pose[6], pose[3])
        natural = np.arctan2(pose[1], pose[0]) + np.pi / 2
        options = [cube_yaw + k * np.pi / 2 for k in range(4)]
        return float(min(options, key=lambda a: abs(_wrap(a - natural))))

    def make_plan(self) -> list[Segment]:
        env = self.env
        pose = env.free_pose(env.target)
        self.planned_target = pose[:3].copy()
        p, yaw = pose[:3], self._grasp_yaw(pose)
        bowl = env.bowl_position()
        above = np.array([p[0], p[1], self.hover])
        over_bowl = np.array([bowl[0], bowl[1], self.hover])
        return [
            Segment("grip", 0.2, grip=self.open_grip, tag="open"),
            # a joint-space swing out of the folded home pose: the tool's orientation changes by
            # ~90°, which a Cartesian path would demand of the wrist in its first step
            Segment("joint", 0.6, above, yaw, tag="approach"),
            Segment("cart", 0.5, np.array([p[0], p[1], p[2] + 0.002]), yaw, tag="descend"),
            Segment("grip", 0.5, grip=self.closed_grip, tag="close"),
            Segment("cart", 0.5, above, yaw, tag="lift"),
            Segment(
                "cart", _move_time(above, over_bowl, 0.25, 0.6, 1.6), over_bowl, yaw, tag="carry"
            ),
            Segment("cart", 0.4, np.array([bowl[0], bowl[1], 0.045]), yaw, tag="lower"),
            Segment("grip", 0.3, grip=self.open_grip, tag="release"),
            Segment("cart", 0.4, over_bowl, yaw, tag="retreat"),
        ]

    def needs_replan(self) -> bool:
        if not self.plan:
            return False
        now = self.env.free_pose(self.env.target)[:3]
        tag = self.plan[0].tag
        if tag == "carry" and self._seg_start is None and self.regrasps < self.max_regrasps:
            missed = np.linalg.norm(now - self.env.tool_position()) > self.held_distance
            self.regrasps += bool(missed)
            return bool(missed)
        if tag not in ("open", "approach", "descend"):
            return False
        return bool(np.linalg.norm(now[:2] - self.planned_target[:2]) > 0.01)


class QArmTableCleanupExpert(Expert):
    """For each object: top-down grasp, lift, joint-space swing to the bin, release."""

    hover = 0.15
    open_grip = 0.1
    closed_grip = 0.9
    max_joint_speed = 3.0  # the QArm's servos follow it within 0.1 rad; slower swings overrun the episode

    def axes(self, yaw: float) -> list[tuple[int, np.ndarray, float]]:
        # tool site: z is the forearm/approach axis; cylinders need no heading
        return [(2, np.array([0.0, 0.0, -1.0]), 0.1)]

    def make_plan(self) -> list[Segment]:
        env = self.env
        bin_p = env.bin_position()
        over_bin = np.array([bin_p[0], bin_p[1], self.hover])
        plan: list[Segment] = [Segment("grip", 0.2, grip=self.open_grip, tag="open")]
        start = self.pos
        for i, name in enumerate(env.remaining_objects()):
            p = env.free_pose(name)[:3]
            above = np.array([p[0], p[1], self.hover])
            slot = np.array([bin_p[0], bin_p[1] + (0.03 if i % 2 else -0.03), 0.075])
            plan += [
                Segment("joint", _move_time(start, above, 0.3, 0.8, 2.0), above, tag="approach"),
                Segment("cart", 0.6, np.array([p[0], p[1], 0.008]), tag="descend"),
                Segment("grip", 0.5, grip=self.closed_grip, tag="close"),
                Segment("cart", 0.5, above, tag="lift"),
                Segment("joint", _move_time(above, over_bin, 0.3, 1.0, 2.0), over_bin, tag="carry"),
                Segment("cart", 0.4, slot, tag="lower"),
                Segment("grip", 0.3, grip=self.open_grip, tag="release"),
                Segment("cart", 0.4, over_bin, tag="retreat"),
            ]
            start = over_bin
        return plan


EXPERTS: dict[str, type[Expert]] = {
    "so101_pick_place": SO101PickPlaceExpert,
    "qarm_table_cleanup": QArmTableCleanupExpert,
}


def make_expert(env: ArmEnv) -> Expert:
    """The scripted expert for ``env`` (its unwrapped scene decides which)."""
    base = env.unwrapped
    name = getattr(base, "scene_name", None)
    if name not in EXPERTS:
        raise ValueError(f"no scripted expert for scene {name!r}; known: {sorted(EXPERTS)}")
    return EXPERTS[name](base)
