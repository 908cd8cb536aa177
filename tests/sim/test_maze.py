"""Maze2D world: D4RL's layout and coordinates against gymnasium_robotics' PointMaze_Large
(its maze map, its cell centres and MuJoCo's own wall-block positions), the expert, and the
LeRobotDataset it writes."""

import itertools

import mujoco
import numpy as np
import pytest

from barrierflow.config import load_recipe
from barrierflow.sim.maze import (
    D4RL_START,
    MazeLayout,
    MazeWorld,
    WaypointController,
    expert_episode,
    from_pointmaze,
    to_pointmaze,
    vector_from_pointmaze,
    vector_to_pointmaze,
)


@pytest.fixture(scope="module")
def world():
    w = MazeWorld()
    yield w
    w.close()


def test_a_world_leaves_no_file_in_the_temp_folder(tmp_path, monkeypatch):
    import tempfile

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))
    MazeWorld().close()
    assert list(tmp_path.iterdir()) == []


def test_layout_is_pointmaze_large_map(world):
    base = world.env.unwrapped
    assert base.maze.maze_map == MazeLayout.large().walls.astype(int).tolist()


def test_transform_matches_pointmaze_cells_and_mujoco_blocks(world):
    """Cell (i, j) at D4RL q = (i, j) lands on PointMaze's own cell centre, and every wall cell
    on the MuJoCo geom ``block_i_j`` (the simulator's truth, not a formula)."""
    base = world.env.unwrapped
    model, data = base.point_env.model, base.point_env.data
    mujoco.mj_forward(model, data)
    layout = MazeLayout.large()
    rows, cols = layout.walls.shape
    for i in range(rows):
        for j in range(cols):
            q = np.array([i, j], dtype=float)
            np.testing.assert_allclose(to_pointmaze(q), base.maze.cell_rowcol_to_xy(np.array([i, j])))
            np.testing.assert_allclose(from_pointmaze(to_pointmaze(q)), q)
            if layout.walls[i, j]:
                gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"block_{i}_{j}")
                np.testing.assert_allclose(data.geom_xpos[gid][:2], to_pointmaze(q), atol=1e-9)


def test_force_axes_follow_the_transform(world):
    """A force along +q0 (D4RL) moves the ball along +q0, measured in MuJoCo's qpos."""
    start = np.array([3.0, 1.0])
    world.reset(start, np.array([7.0, 9.0]))
    for _ in range(10):
        state, _ = world.step(np.array([1.0, 0.0]))
    moved = state[:2] - start
    assert moved[0] > 0.05 and abs(moved[1]) < 1e-6
    np.testing.assert_allclose(vector_from_pointmaze(vector_to_pointmaze(np.array([0.3, -0.7]))), [0.3, -0.7])


def test_d4rl_start_and_goal_cells():
    layout = MazeLayout.large()
    assert layout.cell_of(D4RL_START) == (1, 3)
    assert layout.goal_cell == (7, 9)
    assert layout.is_free(D4RL_START, 0.1) and not layout.is_free((2.0, 2.0))


def test_expert_reaches_goal_along_a_free_path(world):
    layout = world.layout
    path = layout.shortest_path(layout.cell_of(D4RL_START), layout.goal_cell)
    assert all(abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1 for a, b in itertools.pairwise(path))
    assert not any(layout.walls[c] for c in path)
    states, actions, ok = expert_episode(world, np.array(D4RL_START), np.array([7.0, 9.0]), WaypointController())
    assert ok and len(states) == len(actions)
    assert np.linalg.norm(states[-1, :2] - [7.0, 9.0]) < 0.6
    assert np.abs(actions).max() <= 1.0
    # the point mass never overlaps a wall block (MuJoCo contacts keep it out; the ball has radius 0.1)
    assert all(layout.is_free(p, 0.09) for p in states[:, :2])


def test_reset_rejects_points_in_walls(world):
    with pytest.raises(ValueError, match="start"):
        world.reset(np.array([2.0, 2.0]), np.array([7.0, 9.0]))


@pytest.mark.slow
def test_collect_writes_a_loadable_lerobot_dataset(tmp_path):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from barrierflow.sim.maze_collect import collect_maze

    recipe = load_recipe("maze2d")
    result = collect_maze(recipe, tmp_path / "ds", episodes=1)
    assert result.episodes == 1
    ds = LeRobotDataset("barrierflow/maze2d", root=tmp_path / "ds")
    assert ds.meta.total_episodes == 1 and ds.fps == 100
    hf = ds.hf_dataset.with_format("numpy")
    states = np.asarray(hf["observation.state"], dtype=np.float64)
    ep = np.asarray(hf["episode_index"])
    first = states[ep == 0]
    # positions integrate the recorded velocities (semi-implicit Euler at dt = 0.01)
    np.testing.assert_allclose(np.diff(first[:, :2], axis=0), first[1:, 2:] * 0.01, atol=1e-5)
    with pytest.raises(ValueError, match=r"env\.fps"):
        collect_maze(load_recipe("maze2d", ["env.fps=30"]), tmp_path / "bad", episodes=1)


def test_an_overwrite_stopped_before_its_first_episode_keeps_the_earlier_dataset(tmp_path):
    import threading

    from barrierflow.sim.maze_collect import collect_maze

    recipe, out = load_recipe("maze2d"), tmp_path / "ds"
    collect_maze(recipe, out, episodes=1)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    stop = threading.Event()
    stop.set()
    result = collect_maze(recipe, out, episodes=2, overwrite=True, stop=stop)
    assert result.kept_previous and result.episodes == 1
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert collect_maze(recipe, out, episodes=2, overwrite=True).new_episodes == 2
    assert [p.name for p in tmp_path.iterdir()] == ["ds"]  # nothing set aside is left behind
