"""The shared MuJoCo arm environment: joint-position actions in the robot's boundary units,
``pixels`` + ``agent_pos`` (+ ``environment_state``) observations, barrier values in ``info``."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from barrierflow.sim.barriers import SimBarrier, measure, parse_barriers
from barrierflow.sim.robots import RobotSpec


class ArmEnv(gym.Env):
    """A robot in a scene. Subclasses place objects (``_sample_episode``), script scene
    events (``_scene_step``), and define success, the task string and ``environment_state``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}  # noqa: RUF012
    env_state_names: tuple[str, ...] = ()

    def __init__(
        self,
        robot: RobotSpec,
        scene: Path,
        fps: int = 30,
        substeps: int = 16,
        image_size: tuple[int, int] = (96, 96),
        cameras: tuple[str, ...] = ("front", "wrist"),
        max_episode_steps: int = 300,
        barriers: list[dict[str, Any]] | None = None,
        render_mode: str | None = "rgb_array",
    ) -> None:
        if fps <= 0 or substeps <= 0:
            raise ValueError(f"fps={fps}, substeps={substeps}: both must be > 0")
        self.robot = robot
        self.model = mujoco.MjModel.from_xml_path(str(scene))
        self.model.opt.timestep = 1.0 / (fps * substeps)
        self.data = mujoco.MjData(self.model)
        self.fps = fps
        self.substeps = substeps
        self.metadata = {**self.metadata, "render_fps": fps}
        self.render_mode = render_mode
        self.image_size = (int(image_size[0]), int(image_size[1]))
        known_cams = {self.model.camera(i).name for i in range(self.model.ncam)}
        for cam in cameras:
            if cam not in known_cams:
                raise ValueError(f"camera {cam!r}: not in the scene; cameras: {sorted(known_cams)}")
        self.cameras = tuple(cameras)
        self._max_episode_steps = int(max_episode_steps)
        self.barriers: list[SimBarrier] = parse_barriers(barriers or [], self.model)
        self._renderer: mujoco.Renderer | None = None

        self._arm_qpos = np.array([self.model.joint(j).qposadr[0] for j in robot.joints])
        act = self.model.actuator(robot.gripper_actuator)
        self._grip_qpos = self.model.jnt_qposadr[act.trnid[0]]
        self._act_ids = np.array(
            [self.model.actuator(j).id for j in robot.joints] + [act.id], dtype=int
        )
        self._ctrl_lo = self.model.actuator_ctrlrange[self._act_ids, 0]
        self._ctrl_hi = self.model.actuator_ctrlrange[self._act_ids, 1]
        g_lo, g_hi = float(self._ctrl_lo[-1]), float(self._ctrl_hi[-1])
        self._grip_ctrl = (g_lo, g_hi)
        lo = robot.from_joint(self._ctrl_lo, g_lo, g_hi)
        hi = robot.from_joint(self._ctrl_hi, g_lo, g_hi)
        self.action_space = spaces.Box(np.minimum(lo, hi), np.maximum(lo, hi), dtype=np.float32)
        obs: dict[str, spaces.Space] = {
            "agent_pos": spaces.Box(-np.inf, np.inf, (robot.dof,), dtype=np.float32),
            "environment_state": spaces.Box(
                -np.inf, np.inf, (len(self.env_state_names),), dtype=np.float32
            ),
        }
        if self.cameras:
            h, w = self.image_size
            obs["pixels"] = spaces.Dict(
                {c: spaces.Box(0, 255, (h, w, 3), dtype=np.uint8) for c in self.cameras}
            )
        self.observation_space = spaces.Dict(obs)
        self.step_count = 0
        self.episode_rng = np.random.default_rng(0)

    # -- subclass hooks -------------------------------------------------------------------
    task: str = ""

    def _sample_episode(self, rng: np.random.Generator, options: dict[str, Any]) -> None:
        """Place objects for a new episode (qpos already reset to the robot's rest pose)."""

    def _scene_step(self) -> None:
        """Scripted scene events before each control step (e.g. a person moving an object)."""

    def _is_success(self) -> bool:
        return False

    def environment_state(self) -> np.ndarray:
        """Object poses, layout given by ``env_state_names``."""
        return np.zeros(len(self.env_state_names), dtype=np.float32)

    # -- gymnasium API --------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        """New episode; object poses are a deterministic function of ``seed``."""
        super().reset(seed=seed)
        self.episode_rng = np.random.default_rng(seed) if seed is not None else self.np_random
        mujoco.mj_resetData(self.model, self.data)
        rest = np.asarray(self.robot.rest, dtype=np.float64)
        ctrl = self.robot.to_ctrl(rest, *self._grip_ctrl)
        self.data.qpos[self._arm_qpos] = ctrl[:-1]
        self.data.qpos[self._grip_qpos] = ctrl[-1]
        self.data.ctrl[self._act_ids] = ctrl
        self.step_count = 0
        self._sample_episode(self.episode_rng, options or {})
        mujoco.mj_forward(self.model, self.data)
        return self._obs(), self._info()

    def step(self, action: np.ndarray) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        """Apply joint position targets (env units) for one control period of ``substeps``."""
        action = np.asarray(action, dtype=np.float64).reshape(-1)
        if action.shape != (self.robot.dof,) or not np.all(np.isfinite(action)):
            raise ValueError(
                f"action: expected {self.robot.dof} finite values "
                f"({', '.join(self.robot.names)}), got shape {action.shape}"
            )
        action = np.clip(action, self.action_space.low, self.action_space.high)
        self._scene_step()
        self.data.ctrl[self._act_ids] = np.clip(
            self.robot.to_ctrl(action, *self._grip_ctrl), self._ctrl_lo, self._ctrl_hi
        )
        mujoco.mj_step(self.model, self.data, nstep=self.substeps)
        mujoco.mj_forward(self.model, self.data)  # sites of the integrated state (mj_step leaves them a substep old)
        self.step_count += 1
        success = self._is_success()
        info = self._info(success)
        truncated = self.step_count >= self._max_episode_steps
        return self._obs(), float(success), success, truncated, info

    def agent_pos(self) -> np.ndarray:
        """Measured joint positions in env units (arm, gripper)."""
        q = np.concatenate([self.data.qpos[self._arm_qpos], [self.data.qpos[self._grip_qpos]]])
        return self.robot.from_joint(q, *self._grip_ctrl)

    def barrier_values(self) -> dict[str, float]:
        """h of every configured barrier from MuJoCo's own site positions."""
        return measure(self.barriers, self.model, self.data)

    def tool_position(self) -> np.ndarray:
        """World position of the robot's tool site."""
        return self.data.site(self.robot.tool_site).xpos.copy()

    def _obs(self) -> dict[str, Any]:
        obs: dict[str, Any] = {
            "agent_pos": self.agent_pos(),
            "environment_state": self.environment_state(),
        }
        if self.cameras:
            obs["pixels"] = {c: self.render_camera(c) for c in self.cameras}
        return obs

    def _info(self, success: bool = False) -> dict[str, Any]:
        h = self.barrier_values()
        return {
            "is_success": bool(success),
            "task": self.task,
            "h": h,
            "h_min": min(h.values()) if h else float("inf"),
        }

    def render_camera(self, camera: str) -> np.ndarray:
        """One HWC uint8 image from ``camera`` at the configured resolution."""
        if self._renderer is None:
            h, w = self.image_size
            self._renderer = mujoco.Renderer(self.model, h, w)
        self._renderer.update_scene(self.data, camera=camera)
        return self._renderer.render().copy()

    def render(self) -> np.ndarray | None:
        """The first camera's image (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array":
            return None
        return self.render_camera(self.cameras[0] if self.cameras else "front")

    def close(self) -> None:
        """Release the renderer's GL context."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- helpers for scenes -----------------------------------------------------------------
    def set_free_pose(self, body: str, pos: np.ndarray, yaw: float = 0.0) -> None:
        """Put a free-joint body at ``pos`` with heading ``yaw`` and zero velocity."""
        jnt = self.model.body(body).jntadr[0]
        adr = self.model.jnt_qposadr[jnt]
        vadr = self.model.jnt_dofadr[jnt]
        self.data.qpos[adr : adr + 3] = pos
        self.data.qpos[adr + 3 : adr + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        self.data.qvel[vadr : vadr + 6] = 0.0

    def free_pose(self, body: str) -> np.ndarray:
        """Position (3) and quaternion wxyz (4) of a free-joint body."""
        adr = self.model.jnt_qposadr[self.model.body(body).jntadr[0]]
        return self.data.qpos[adr : adr + 7].copy()
