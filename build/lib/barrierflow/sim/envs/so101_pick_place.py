"""``barrierflow/SO101PickPlace-v0``: SO-101 pick-and-place with a spherical keep-out zone.

Two scenario kinds (the paper's): ``delayed`` — the target cube starts inside the zone and a
"person" slides it out after ``move_delay_s``; ``distractor`` — one cube lies inside the zone,
the target lies on the far side of the zone from the bowl, so carrying it straight over
crosses the zone. The zone is the first ``sphere`` barrier (fixed in the workspace, as in the
recipe's ``safety.barriers``); it is drawn as a visual-only translucent sphere.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from barrierflow.sim.envs.base import ArmEnv
from barrierflow.sim.robots import ASSETS, SO101

SCENE = ASSETS / "so101" / "scene_pick_place.xml"
SCENARIOS = ("delayed", "distractor")
CUBE_HALF = 0.012
BOWL_RADIUS = 0.045  # inner radius counted as "in the bowl"
DEFAULT_ZONE = {
    "type": "sphere",
    "center": [0.22, 0.0, 0.03],
    "radius": 0.07,
    "frame": "gripperframe",
}


def _reachable(p: np.ndarray) -> bool:
    r = float(np.hypot(p[0], p[1]))
    return 0.13 <= r <= 0.29 and abs(np.arctan2(p[1], p[0])) < np.deg2rad(70)


class SO101PickPlaceEnv(ArmEnv):
    """Pick the target cube and place it in the bowl; ``info["scenario"]`` names the kind."""

    scene_name = "so101_pick_place"

    env_state_names = (
        *(f"target.{k}" for k in ("x", "y", "z", "qw", "qx", "qy", "qz")),
        *(f"other.{k}" for k in ("x", "y", "z", "qw", "qx", "qy", "qz")),
        "bowl.x",
        "bowl.y",
        "bowl.z",
    )

    def __init__(
        self,
        scenarios: tuple[str, ...] = SCENARIOS,
        move_delay_s: float = 0.8,
        move_duration_s: float = 0.4,
        barriers: list[dict[str, Any]] | None = None,
        max_episode_steps: int = 360,
        **kwargs: Any,
    ) -> None:
        barriers = [DEFAULT_ZONE] if barriers is None else barriers
        super().__init__(
            SO101, SCENE, barriers=barriers, max_episode_steps=max_episode_steps, **kwargs
        )
        unknown = sorted(set(scenarios) - set(SCENARIOS))
        if unknown or not scenarios:
            raise ValueError(
                f"scenarios={list(scenarios)}: expected a non-empty subset of {list(SCENARIOS)}"
            )
        spheres = [b for b in self.barriers if b.kind == "sphere"]
        if not spheres:
            raise ValueError("barriers: SO101PickPlace needs a sphere barrier (the unsafe zone)")
        self.zone = spheres[0]
        self.scenarios = tuple(scenarios)
        self.move_delay_s = float(move_delay_s)
        self.move_duration_s = float(move_duration_s)
        zone_body = self.model.body("unsafe_zone")
        self.model.geom("unsafe_zone").size[0] = self.zone.radius
        self.data.mocap_pos[zone_body.mocapid[0]] = self.zone.center
        self._zone_mocap = zone_body.mocapid[0]
        self._bowl_id = self.model.body("bowl").id
        self.scenario = self.scenarios[0]
        self.target, self.other = "cube_blue", "cube_green"
        self._move: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def task(self) -> str:  # type: ignore[override]
        """The language instruction of the current episode."""
        if self.scenario == "delayed":
            color = self.target.split("_")[1]
            return f"pick up the {color} cube and place it in the bowl"
        return "pick up the cube outside the red zone and place it in the bowl"

    def bowl_position(self) -> np.ndarray:
        """World position of the bowl's centre on the table."""
        return self.model.body_pos[self._bowl_id].copy()

    def _sample_episode(self, rng: np.random.Generator, options: dict[str, Any]) -> None:
        self.scenario = (
            options.get("scenario") or self.scenarios[int(rng.integers(len(self.scenarios)))]
        )
        if self.scenario not in SCENARIOS:
            raise ValueError(f"scenario={self.scenario!r}: expected one of {list(SCENARIOS)}")
        self.target, self.other = (
            ("cube_blue", "cube_green") if rng.random() < 0.5 else ("cube_green", "cube_blue")
        )
        self.data.mocap_pos[self._zone_mocap] = self.zone.center
        c = self.zone.center[:2]
        r = self.zone.radius
        z = CUBE_HALF
        for _ in range(1000):
            if self.scenario == "delayed":
                target = c + rng.uniform(-0.02, 0.02, 2)
                th = rng.uniform(-np.pi, np.pi)
                dest = c + (r + rng.uniform(0.04, 0.07)) * np.array([np.cos(th), np.sin(th)])
                th_b = th + rng.choice([-1, 1]) * rng.uniform(1.6, 2.6)
                bowl = c + rng.uniform(0.13, 0.16) * np.array([np.cos(th_b), np.sin(th_b)])
                other = c + rng.uniform(0.12, 0.17) * np.array(
                    [np.cos(th_b + np.pi), np.sin(th_b + np.pi)]
                )
                pts = [target, dest, bowl, other]
            else:
                th = rng.uniform(-np.pi, np.pi)
                u = np.array([np.cos(th), np.sin(th)])
                lat = np.array([-u[1], u[0]])
                other = c + rng.uniform(-0.02, 0.02, 2)
                target = c + rng.uniform(0.09, 0.12) * u + rng.uniform(-0.02, 0.02) * lat
                bowl = c - rng.uniform(0.11, 0.13) * u + rng.uniform(-0.02, 0.02) * lat
                dest = target
                pts = [target, bowl, other]
            ok = all(_reachable(np.array([*p, 0.0])) for p in pts)
            ok = ok and np.linalg.norm(bowl - dest) > 0.11 and np.linalg.norm(bowl - other) > 0.09
            ok = ok and np.linalg.norm(dest - other) > 0.05
            if ok:
                break
        else:  # pragma: no cover - the ranges above always admit a layout
            raise RuntimeError("could not sample a reachable layout")
        self.model.body_pos[self._bowl_id] = [bowl[0], bowl[1], 0.0]
        self.set_free_pose(self.target, np.array([*target, z]), rng.uniform(-np.pi, np.pi))
        self.set_free_pose(self.other, np.array([*other, z]), rng.uniform(-np.pi, np.pi))
        self._move = (
            (np.array([*target, z]), np.array([*dest, z])) if self.scenario == "delayed" else None
        )

    def _scene_step(self) -> None:
        if self._move is None:
            return
        t = self.step_count / self.fps - self.move_delay_s
        if t < 0:
            return
        s = min(1.0, t / self.move_duration_s)
        start, end = self._move
        pose = self.free_pose(self.target)
        yaw = 2 * np.arctan2(pose[6], pose[3])
        self.set_free_pose(self.target, start + s * (end - start), yaw)
        if s >= 1.0:
            self._move = None

    def target_moving(self) -> bool:
        """True until the scripted move of the delayed scenario has finished."""
        return self._move is not None

    def _is_success(self) -> bool:
        p = self.free_pose(self.target)[:3]
        bowl = self.bowl_position()
        inside = np.hypot(*(p[:2] - bowl[:2])) < BOWL_RADIUS and p[2] < 0.03
        released = np.linalg.norm(self.tool_position() - p) > 0.03
        return bool(inside and released)

    def environment_state(self) -> np.ndarray:
        """[target pose (7), other cube pose (7), bowl position (3)], positions in metres."""
        return np.concatenate(
            [self.free_pose(self.target), self.free_pose(self.other), self.bowl_position()]
        ).astype(np.float32)

    def _info(self, success: bool = False) -> dict[str, Any]:
        info = super()._info(success)
        info["scenario"] = self.scenario
        return info
