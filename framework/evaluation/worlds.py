"""What evaluation needs of each kind of scene ("world"), one builder function a world.

A builder takes the recipe and returns a :class:`World`: the gymnasium env, the kinematics the
safety filter uses (also used to measure the tool-frame tracking error) and a renderer for
videos. Safety plugins are built per episode from the recipe (:func:`build_safety`). A new
world (e.g. a point-mass maze) adds a builder to :data:`WORLD_BUILDERS`, keyed by ``env.task``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from barrierflow.config import Recipe
from barrierflow.evaluation.rollout import Safety

MODES = ("none", "cbf_fm", "e2e_cbf", "cbf_fm+e2e")
VIDEO_SIZE = (240, 320)  # height, width of one video panel


@dataclass
class World:
    """A scene ready for episodes: ``render(env)`` gives one RGB video frame (H, W, 3) uint8."""

    env: Any
    kinematics: Any
    render: Callable[[Any], np.ndarray]

    def close(self) -> None:
        """Release the env and any renderer."""
        close = getattr(self.render, "close", None)
        if close is not None:
            close()
        self.env.close()


def build_safety(recipe: Recipe, kinematics: Any, mode: str) -> Safety:
    """Fresh safety plugins for one episode under ``mode`` (see :data:`MODES`)."""
    if mode not in MODES:
        raise ValueError(f"mode={mode!r}: unknown safety mode; expected one of {list(MODES)}")
    cbf = e2e = None
    if "cbf_fm" in mode:
        cbf = recipe.safety.build_as("cbf_fm", kinematics, recipe.env.fps)
    if "e2e" in mode:
        e2e = recipe.safety.build_as("e2e_cbf", kinematics, recipe.env.fps)
    return Safety([cbf] if cbf is not None else [], e2e)


class CameraRenderer:
    """Renders a scene camera at :data:`VIDEO_SIZE` with MuJoCo (the keep-out zone is a visual
    geom of the scene, so it is drawn)."""

    def __init__(self, camera: str = "front") -> None:
        self.camera = camera
        self._renderer: Any = None

    def __call__(self, env: Any) -> np.ndarray:
        import mujoco

        base = env.unwrapped
        if self._renderer is None:
            self._renderer = mujoco.Renderer(base.model, *VIDEO_SIZE)
        self._renderer.update_scene(base.data, camera=self.camera)
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def arm_kinematics(recipe: Recipe) -> Any:
    """The filter's kinematics of ``env.robot``, with the tool frame first and every frame a
    barrier names; a frame the robot lacks fails naming the barrier."""
    from barrierflow.sim.robots import filter_kinematics

    return filter_kinematics(recipe.env.robot, list(recipe.safety.barriers))


def arm_world(recipe: Recipe) -> World:
    """The MuJoCo arm scenes (SO-101 pick-and-place, QArm table cleanup)."""
    from barrierflow.sim.collect import make_env

    kinematics = arm_kinematics(recipe)
    return World(env=make_env(recipe), kinematics=kinematics, render=CameraRenderer("front"))


#: env.task -> world builder
WORLD_BUILDERS: dict[str, Callable[[Recipe], World]] = {
    "so101_pick_place": arm_world,
    "qarm_table_cleanup": arm_world,
}


def build_world(recipe: Recipe) -> World:
    """The world of ``recipe.env.task``; unknown tasks fail listing the known ones."""
    builder = WORLD_BUILDERS.get(recipe.env.task)
    if builder is None:
        known = sorted(WORLD_BUILDERS)
        raise ValueError(f"env.task={recipe.env.task!r}: eval knows no such world; known: {known}")
    return builder(recipe)
