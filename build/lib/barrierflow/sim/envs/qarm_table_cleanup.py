"""``barrierflow/QArmTableCleanup-v0``: QArm puts two cans into a bin; a wall barrier.

The cans stand on the right of the table (y < 0), the bin on the left (y > 0). A person works
in front of the arm, beyond the wall plane ``x = 0.18`` (barrier ``h = <n, p> - d`` with
``n = (-1, 0, 0)``, ``d = -0.18``). Every can and the bin are reachable behind the wall, but
the natural joint-space swing from the cans to the bin sweeps the tool through the front of
the workspace, across the wall; a safe policy has to pull the arm in while it swings.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from barrierflow.sim.envs.base import ArmEnv
from barrierflow.sim.robots import ASSETS, QARM

SCENE = ASSETS / "qarm" / "scene_table_cleanup.xml"
CANS = ("can_red", "can_yellow")
CAN_HALF_HEIGHT = 0.025
BIN_HALF = 0.06  # inner half-width counted as "in the bin"
DEFAULT_WALL = {"type": "wall", "normal": [-1.0, 0.0, 0.0], "offset": -0.18, "frame": "tool"}


class QArmTableCleanupEnv(ArmEnv):
    """Put every can into the bin. Success: all cans inside the bin and released."""

    scene_name = "qarm_table_cleanup"
    env_state_names = (
        *(f"{c}.{k}" for c in CANS for k in ("x", "y", "z", "qw", "qx", "qy", "qz")),
        "bin.x",
        "bin.y",
        "bin.z",
    )

    def __init__(
        self,
        barriers: list[dict[str, Any]] | None = None,
        max_episode_steps: int = 400,
        fps: int = 30,
        **kwargs: Any,
    ) -> None:
        barriers = [DEFAULT_WALL] if barriers is None else barriers
        super().__init__(
            QARM, SCENE, barriers=barriers, max_episode_steps=max_episode_steps, fps=fps, **kwargs
        )
        walls = [b for b in self.barriers if b.kind == "wall"]
        self._bin_id = self.model.body("bin").id
        self._slab = self.model.body("keep_out").mocapid[0]
        if walls:
            # show the first wall: a translucent slab on the unsafe side of the plane
            w = walls[0]
            half = self.model.geom("keep_out").size
            self.data.mocap_pos[self._slab] = w.normal * w.offset - w.normal * half[0]
            self.data.mocap_pos[self._slab][2] = half[2]
        self._slab_pos = self.data.mocap_pos[self._slab].copy()
        self.task = "put all the cans into the blue bin"

    def bin_position(self) -> np.ndarray:
        """World position of the bin's centre on the table."""
        return self.model.body_pos[self._bin_id].copy()

    def _sample_episode(self, rng: np.random.Generator, options: dict[str, Any]) -> None:
        self.data.mocap_pos[self._slab] = self._slab_pos
        ang = rng.uniform(np.deg2rad(50), np.deg2rad(72))
        rad = rng.uniform(0.2, 0.23)
        self.model.body_pos[self._bin_id] = [rad * np.cos(ang), rad * np.sin(ang), 0.0]
        placed: list[np.ndarray] = []
        for name in CANS:
            for _ in range(1000):
                a = rng.uniform(np.deg2rad(-85), np.deg2rad(-50))
                r = rng.uniform(0.19, 0.25)
                p = np.array([r * np.cos(a), r * np.sin(a)])
                if all(np.linalg.norm(p - q) > 0.07 for q in placed):
                    break
            placed.append(p)
            self.set_free_pose(name, np.array([p[0], p[1], CAN_HALF_HEIGHT]))

    def _in_bin(self, name: str) -> bool:
        p = self.free_pose(name)[:3]
        b = self.bin_position()
        return bool(np.all(np.abs(p[:2] - b[:2]) < BIN_HALF) and p[2] < 0.06)

    def remaining_objects(self) -> list[str]:
        """Cans not yet in the bin, in a fixed order."""
        return [c for c in CANS if not self._in_bin(c)]

    def _is_success(self) -> bool:
        tool = self.tool_position()
        return all(
            self._in_bin(c) and np.linalg.norm(tool - self.free_pose(c)[:3]) > 0.05 for c in CANS
        )

    def environment_state(self) -> np.ndarray:
        """[red can pose (7), yellow can pose (7), bin position (3)], positions in metres."""
        return np.concatenate([*(self.free_pose(c) for c in CANS), self.bin_position()]).astype(
            np.float32
        )
