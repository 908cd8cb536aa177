"""``barrierflow collect recipes/maze2d.yaml``: expert plans through PointMaze_Large written as
a LeRobotDataset v3 (D4RL's maze2d generator: a planner through the maze + a waypoint controller).

Each episode drives from a random free point to a random other free point (cell centre ±
0.25, as PointMaze resets) along the breadth-first cell path. Features, in D4RL world
coordinates (see :mod:`barrierflow.sim.maze`): ``observation.state`` (q0, q1, q̇0, q̇1) and
``action`` (the controller's force). Episodes the controller does not finish are dropped.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from lerobot.utils.constants import OBS_STATE

from barrierflow.config.recipe import Recipe
from barrierflow.sim.collect import CollectResult, close_dataset, drop_replaced, prepare_out, restore_unreplaced
from barrierflow.sim.maze import MazeWorld, WaypointController, expert_episode
from barrierflow.training.lerobot_data import hf_progress_bars_off

TASK = "maze2d-large: drive the point mass to the goal"
FEATURES = {
    OBS_STATE: {"dtype": "float32", "shape": (4,), "names": ["q0", "q1", "q0_vel", "q1_vel"]},
    "action": {"dtype": "float32", "shape": (2,), "names": ["force_q0", "force_q1"]},
}
MIN_CELLS = 3  # start and goal at least this many cells apart along the maze


def random_endpoints(world: MazeWorld, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A start and a goal: free cells ≥ ``MIN_CELLS`` apart, each jittered by ±0.25."""
    free = world.layout.free_cells()
    while True:
        a, b = rng.choice(len(free), 2, replace=False)
        if len(world.layout.shortest_path(free[a], free[b])) > MIN_CELLS:
            return (np.array(free[a]) + rng.uniform(-0.25, 0.25, 2), np.array(free[b]) + rng.uniform(-0.25, 0.25, 2))


@hf_progress_bars_off()
def collect_maze(
    recipe: Recipe,
    out: str | Path,
    episodes: int | None = None,
    overwrite: bool = False,
    resume: bool = False,
    stop: threading.Event | None = None,
    on_episode: Callable[[CollectResult], None] | None = None,
) -> CollectResult:
    """Write ``episodes`` expert episodes of PointMaze_Large to a LeRobotDataset at ``out``
    (arguments as :func:`barrierflow.sim.collect.collect`; no resume: it is fast to redo)."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    if resume:
        raise ValueError("resume: maze2d collection is fast; regenerate it (overwrite) instead")
    n_target = int(episodes if episodes is not None else recipe.dataset.episodes)
    if n_target < 1:
        raise ValueError(f"episodes={n_target}: expected at least 1")
    world = MazeWorld(max_episode_steps=recipe.env.max_episode_steps or 1000)
    fps = round(1.0 / world.dt)
    if recipe.env.fps != fps:
        raise ValueError(f"env.fps={recipe.env.fps}: PointMaze_Large steps at {fps} Hz; set env.fps: {fps}")
    out = Path(out).expanduser().resolve()
    _, replaced = prepare_out(out, overwrite, False)
    repo_id = recipe.dataset.repo_id or f"barrierflow/{recipe.name}"
    try:
        ds = LeRobotDataset.create(repo_id, fps=fps, features=FEATURES, root=out, robot_type="point_mass",
                                   use_videos=False)
    except BaseException:
        restore_unreplaced(out, replaced, None)
        raise
    rng = np.random.default_rng(recipe.dataset.seed)
    controller = WaypointController()
    result = CollectResult(out, 0, 0, 0, 0, 0, 0, 0.0)
    stop = stop or threading.Event()
    t0 = time.perf_counter()
    try:
        while result.episodes < n_target and not stop.is_set():
            start, goal = random_endpoints(world, rng)
            states, actions, ok = expert_episode(world, start, goal, controller)
            result.attempts += 1
            if not ok:
                continue
            result.successes += 1
            for state, action in zip(states, actions, strict=True):
                ds.add_frame(
                    {OBS_STATE: state.astype(np.float32), "action": action.astype(np.float32), "task": TASK}
                )
            ds.save_episode()
            drop_replaced(replaced)
            replaced = None
            result.episodes += 1
            result.new_episodes += 1
            result.frames += len(states)
            if on_episode is not None:
                on_episode(result)
    finally:
        close_dataset(ds, result, stop, t0)
        world.close()
        restore_unreplaced(out, replaced, result)
    return result
