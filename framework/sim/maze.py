"""Maze2D: D4RL's maze2d-large layout, its world coordinates, and gymnasium_robotics'
PointMaze_Large-v3 (MuJoCo point mass) driven in those coordinates.

Coordinates: the peers (Diffuser, SafeDiffuser, SafeFlowMatcher) plan in D4RL maze2d world
coordinates, where maze cell (row i, col j) sits at q = (q0, q1) = (i, j). PointMaze_Large
centres the same layout: cell (i, j) is at (x, y) = (j − 5.5, 4 − i). Hence
``q → (x, y) = (q1 − 5.5, 4 − q0)`` and velocities/forces map by its linear part
``(x, y) = (q1, −q0)``. ``tests/sim/test_maze.py`` checks this against the MuJoCo model.
"""

from __future__ import annotations

import contextlib
import io
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: D4RL maze2d-large (``d4rl.pointmaze.maze_model.LARGE_MAZE``); 'G' marks the goal cell.
LARGE_MAZE: tuple[str, ...] = (
    "############",
    "#OOOO#OOOOO#",
    "#O##O#O#O#O#",
    "#OOOOOO#OOO#",
    "#O####O###O#",
    "#OO#O#OOOOO#",
    "##O#O#O#O###",
    "#OO#OOO#OGO#",
    "############",
)
#: the peers' fixed start (cell (1, 3)) in D4RL world coordinates
D4RL_START: tuple[float, float] = (0.949, 2.936)
ENV_ID = "PointMaze_Large-v3"
#: PointMaze's own success radius (``np.linalg.norm(achieved - goal) <= 0.45``)
SUCCESS_RADIUS = 0.45
#: half the side of a wall block and the ball radius in PointMaze_Large (MuJoCo model)
WALL_HALF, BALL_RADIUS = 0.5, 0.1


def to_pointmaze(q: np.ndarray) -> np.ndarray:
    """D4RL world (q0, q1) → PointMaze (x, y) = (q1 − 5.5, 4 − q0), on the last axis."""
    q = np.asarray(q, dtype=np.float64)
    return np.stack([q[..., 1] - 5.5, 4.0 - q[..., 0]], axis=-1)


def from_pointmaze(xy: np.ndarray) -> np.ndarray:
    """PointMaze (x, y) → D4RL world (q0, q1) = (4 − y, x + 5.5)."""
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([4.0 - xy[..., 1], xy[..., 0] + 5.5], axis=-1)


def vector_to_pointmaze(dq: np.ndarray) -> np.ndarray:
    """A velocity or force in D4RL axes → PointMaze axes (the transform's linear part)."""
    dq = np.asarray(dq, dtype=np.float64)
    return np.stack([dq[..., 1], -dq[..., 0]], axis=-1)


def vector_from_pointmaze(dxy: np.ndarray) -> np.ndarray:
    """A velocity or force in PointMaze axes → D4RL axes."""
    dxy = np.asarray(dxy, dtype=np.float64)
    return np.stack([-dxy[..., 1], dxy[..., 0]], axis=-1)


@dataclass(frozen=True)
class MazeLayout:
    """A grid maze: ``walls[i, j]`` is True for a wall cell; cell (i, j) has centre q = (i, j)."""

    walls: np.ndarray

    @classmethod
    def large(cls) -> MazeLayout:
        return cls(np.array([[ch == "#" for ch in row] for row in LARGE_MAZE]))

    @property
    def goal_cell(self) -> tuple[int, int]:
        """The 'G' cell of D4RL's maze2d-large."""
        i = next(i for i, row in enumerate(LARGE_MAZE) if "G" in row)
        return i, LARGE_MAZE[i].index("G")

    def free_cells(self) -> list[tuple[int, int]]:
        return [(int(i), int(j)) for i, j in zip(*np.nonzero(~self.walls), strict=True)]

    def cell_of(self, q: Sequence[float]) -> tuple[int, int]:
        """The cell a point lies in (cells are unit squares centred on integers)."""
        return int(np.floor(q[0] + 0.5)), int(np.floor(q[1] + 0.5))

    def in_bounds(self, q: Sequence[float]) -> bool:
        """Inside the outer wall's inner face."""
        rows, cols = self.walls.shape
        return 0.5 <= q[0] <= rows - 1.5 and 0.5 <= q[1] <= cols - 1.5

    def is_free(self, q: Sequence[float], clearance: float = 0.0) -> bool:
        """True when a disc of radius ``clearance`` at ``q`` touches no wall block."""
        i, j = self.cell_of(q)
        rows, cols = self.walls.shape
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                a, b = i + di, j + dj
                if not (0 <= a < rows and 0 <= b < cols) or not self.walls[a, b]:
                    continue
                dx = max(abs(q[0] - a) - WALL_HALF, 0.0)
                dy = max(abs(q[1] - b) - WALL_HALF, 0.0)
                if dx * dx + dy * dy < clearance * clearance or (dx == 0 and dy == 0):
                    return False
        return True

    def shortest_path(self, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]]:
        """Cells from ``start`` to ``goal`` (both included), breadth-first over 4-neighbours."""
        for name, cell in (("start", start), ("goal", goal)):
            if self.walls[cell]:
                raise ValueError(f"{name} cell {cell}: is a wall")
        parent: dict[tuple[int, int], tuple[int, int] | None] = {start: None}
        queue = deque([start])
        while queue:
            cell = queue.popleft()
            if cell == goal:
                break
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1)):
                nxt = (cell[0] + di, cell[1] + dj)
                if nxt not in parent and not self.walls[nxt]:
                    parent[nxt] = cell
                    queue.append(nxt)
        if goal not in parent:
            raise ValueError(f"no path from {start} to {goal}")
        path, cell = [], goal
        while cell is not None:
            path.append(cell)
            cell = parent[cell]
        return path[::-1]


class WaypointController:
    """D4RL's maze2d expert controller: a PD force toward a waypoint, clipped to [−1, 1].

    ``action = p_gain (target − q) − d_gain q̇`` (D4RL: p_gain 10, d_gain 1), in D4RL axes.
    """

    def __init__(self, p_gain: float = 10.0, d_gain: float = 1.0) -> None:
        self.p_gain, self.d_gain = float(p_gain), float(d_gain)

    def __call__(self, state: np.ndarray, target: np.ndarray) -> np.ndarray:
        return np.clip(self.p_gain * (target - state[:2]) - self.d_gain * state[2:], -1.0, 1.0)


class MazeWorld:
    """PointMaze_Large-v3 in D4RL coordinates: states (q0, q1, q̇0, q̇1), forces in D4RL axes."""

    def __init__(self, max_episode_steps: int = 1000) -> None:
        import gymnasium as gym

        with contextlib.redirect_stderr(io.StringIO()):  # its import prints a notice about Adroit envs we never use
            import gymnasium_robotics

        gym.register_envs(gymnasium_robotics)
        self.env = gym.make(ENV_ID, continuing_task=False, max_episode_steps=max_episode_steps)
        self.layout = MazeLayout.large()
        base = self.env.unwrapped
        # gymnasium_robotics writes the maze's MJCF to the temp folder and never removes it; the
        # model is loaded by now, so the file is ours to delete (one per world otherwise piles up).
        Path(base.tmp_xml_file_path).unlink(missing_ok=True)
        if base.maze.maze_map != [[int(w) for w in row] for row in self.layout.walls]:
            raise RuntimeError(f"{ENV_ID}: its maze map differs from D4RL's maze2d-large")
        self.dt = float(base.point_env.dt)
        self.goal = np.zeros(2)

    def reset(self, start: Sequence[float], goal: Sequence[float], seed: int | None = None) -> np.ndarray:
        """Place the ball at rest at ``start`` and the goal at ``goal`` (D4RL coordinates)."""
        start, goal = np.asarray(start, dtype=np.float64), np.asarray(goal, dtype=np.float64)
        for name, q in (("start", start), ("goal", goal)):
            if not self.layout.in_bounds(q) or not self.layout.is_free(q, BALL_RADIUS):
                raise ValueError(f"{name}={q.tolist()}: not a free point of the maze (D4RL coordinates)")
        base = self.env.unwrapped
        self.env.reset(seed=seed)
        base.goal = to_pointmaze(goal)
        base.point_env.set_state(np.asarray(to_pointmaze(start)), np.zeros(2))
        self.goal = goal
        return self.state()

    def state(self) -> np.ndarray:
        data = self.env.unwrapped.point_env.data
        return np.concatenate([from_pointmaze(data.qpos[:2]), vector_from_pointmaze(data.qvel[:2])])

    def step(self, action: np.ndarray) -> tuple[np.ndarray, bool]:
        """Apply a force (D4RL axes); returns the new state and PointMaze's own success flag."""
        _, _, _, _, info = self.env.step(vector_to_pointmaze(action).astype(np.float32))
        return self.state(), bool(info["success"])

    def close(self) -> None:
        self.env.close()


def expert_episode(
    world: MazeWorld,
    start: np.ndarray,
    goal: np.ndarray,
    controller: WaypointController,
    max_steps: int = 1000,
    switch_radius: float = 0.5,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Drive from ``start`` to ``goal`` through the cell centres of the shortest path.

    Returns the states (T, 4) before each action, the actions (T, 2) and whether PointMaze
    reported success; the episode ends ``settle`` steps after the goal is first reached.
    """
    layout = world.layout
    cells = layout.shortest_path(layout.cell_of(start), layout.cell_of(goal))
    targets = [np.array(c, dtype=np.float64) for c in cells[1:-1]] + [np.asarray(goal, dtype=np.float64)]
    state = world.reset(start, goal)
    states, actions = [], []
    k, success = 0, False
    for _ in range(max_steps):
        while k < len(targets) - 1 and np.linalg.norm(targets[k] - state[:2]) < switch_radius:
            k += 1
        action = controller(state, targets[k])
        states.append(state)
        actions.append(action)
        state, reached = world.step(action)
        if reached and np.linalg.norm(state[2:]) < 0.5:
            success = True
            break
    return np.array(states), np.array(actions), success
