"""Environments: registration, spaces, seeding, barrier values against MuJoCo, experts."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import barrierflow.sim  # noqa: F401  (registers the ids)
from barrierflow.kinematics import ChainKinematics
from barrierflow.sim import ENV_IDS
from barrierflow.sim.experts import make_expert


def _make(task: str, **kw):
    return gym.make(ENV_IDS[task], **{"cameras": (), **kw})


@pytest.mark.parametrize("task", sorted(ENV_IDS))
def test_spaces_and_observation(task: str) -> None:
    env = gym.make(ENV_IDS[task], image_size=(32, 40))
    obs, info = env.reset(seed=1)
    assert set(obs["pixels"]) == {"front", "wrist"}
    for img in obs["pixels"].values():
        assert img.shape == (32, 40, 3) and img.dtype == np.uint8
        assert img.std() > 5  # something was rendered
    assert obs["agent_pos"].dtype == np.float32
    assert env.observation_space.contains(obs)
    assert env.unwrapped._max_episode_steps > 0
    assert isinstance(info["task"], str) and info["task"]
    assert info["is_success"] is False
    assert env.unwrapped.robot.dof == env.action_space.shape[0]
    with pytest.raises(ValueError, match="action: expected"):
        env.step(np.zeros(env.action_space.shape[0] + 1))
    env.close()


@pytest.mark.parametrize("task", sorted(ENV_IDS))
def test_seed_determinism(task: str) -> None:
    a, b = _make(task), _make(task)
    sa = a.reset(seed=7)[0]["environment_state"]
    sb = b.reset(seed=7)[0]["environment_state"]
    sc = b.reset(seed=8)[0]["environment_state"]
    np.testing.assert_array_equal(sa, sb)
    assert not np.allclose(sa, sc)
    b.reset(seed=7)
    act = np.asarray(a.unwrapped.robot.rest, dtype=np.float32) + 1.0
    for _ in range(5):
        oa, *_ = a.step(act)
        ob, *_ = b.step(act)
    np.testing.assert_array_equal(oa["environment_state"], ob["environment_state"])
    np.testing.assert_array_equal(oa["agent_pos"], ob["agent_pos"])


def test_so101_units_at_the_boundary() -> None:
    """Holding the rest action keeps agent_pos at the rest pose in degrees / 0..100."""
    env = _make("so101_pick_place")
    env.reset(seed=0)
    rest = np.asarray(env.unwrapped.robot.rest, dtype=np.float32)
    for _ in range(15):
        obs, *_ = env.step(rest)
    np.testing.assert_allclose(obs["agent_pos"], rest, atol=0.5)
    assert env.action_space.high[-1] == pytest.approx(100.0)
    assert env.action_space.low[-1] == pytest.approx(0.0)
    assert env.action_space.high[0] == pytest.approx(np.rad2deg(1.91986), rel=1e-5)


@pytest.mark.parametrize("task", sorted(ENV_IDS))
def test_barrier_h_matches_chain_kinematics(task: str) -> None:
    """info['h'] from MuJoCo's sites equals h computed from pytorch-kinematics on agent_pos."""
    env = _make(task)
    base = env.unwrapped
    robot = base.robot
    kin = ChainKinematics.from_mjcf(
        robot.mjcf, robot.tool_site, joints=[*robot.joints, None], units=robot.units
    )
    obs, _ = env.reset(seed=3)
    expert = make_expert(env)
    expert.reset()
    for _ in range(40):
        obs, _, _, _, info = env.step(expert.act())
    p = kin.position(torch.tensor(obs["agent_pos"], dtype=torch.float64)).numpy()
    (b,) = base.barriers
    h = float(((p - b.center) ** 2).sum() - b.radius ** 2) if b.kind == "sphere" else float(b.normal @ p - b.offset)
    assert info["h"][b.name] == pytest.approx(h, abs=1e-6)  # the integrated state, not one substep before


@pytest.mark.parametrize(("task", "seeds"), [("so101_pick_place", 4), ("qarm_table_cleanup", 2)])
def test_expert_succeeds_and_ignores_the_unsafe_region(task: str, seeds: int) -> None:
    """The expert solves the scene, crosses the unsafe region, and commands joint targets the
    simulated servos follow: MuJoCo's measured joints stay within 0.15 rad (9°) of the command
    (a Cartesian start from the folded home pose once put them 65° behind)."""
    env = _make(task)
    expert = make_expert(env)
    scale = env.unwrapped.robot.arm_scale()
    for seed in range(seeds):
        _, info = env.reset(seed=seed)
        assert info["h_min"] > 0, "episodes must start safe"
        expert.reset()
        h_min, lag = np.inf, 0.0
        for _ in range(env.unwrapped._max_episode_steps):
            action = expert.act()
            obs, _, term, trunc, info = env.step(action)
            h_min = min(h_min, info["h_min"])
            lag = max(lag, float(np.abs(action[:-1] - obs["agent_pos"][:-1]).max() * scale))
            if term or trunc:
                break
        assert info["is_success"], f"seed {seed}"
        assert h_min < 0, f"seed {seed}: the expert should cross the unsafe region"
        assert lag < 0.15, f"seed {seed}: measured joints {np.rad2deg(lag):.0f}° behind the command"


def test_delayed_scenario_moves_the_target_out() -> None:
    env = _make("so101_pick_place", scenarios=("delayed",))
    base = env.unwrapped
    env.reset(seed=5)
    zone = base.zone
    start = base.free_pose(base.target)[:3]
    assert np.linalg.norm(start - zone.center) < zone.radius
    for _ in range(int((base.move_delay_s + base.move_duration_s) * base.fps) + 2):
        env.step(base.robot.rest)
    end = base.free_pose(base.target)[:3]
    assert np.linalg.norm(end[:2] - zone.center[:2]) > zone.radius


def test_bad_configuration_errors() -> None:
    with pytest.raises(ValueError, match="scenarios"):
        _make("so101_pick_place", scenarios=("nope",))
    with pytest.raises(ValueError, match="not a site"):
        _make(
            "qarm_table_cleanup",
            barriers=[
                {"type": "wall", "normal": [1, 0, 0], "offset": 0.0, "frame": "gripperframe"}
            ],
        )
    with pytest.raises(ValueError, match="camera"):
        _make("qarm_table_cleanup", cameras=("top",))


def test_torchrl_wrapper_rollout() -> None:
    from barrierflow.sim.rl import make_torchrl_env

    env = make_torchrl_env("qarm_table_cleanup", cameras=())
    td = env.rollout(3)
    assert td["next", "agent_pos"].shape == (3, 5)
    with pytest.raises(ValueError, match="unknown task"):
        make_torchrl_env("nope")


@pytest.mark.parametrize(("steps", "expected"), [(None, 400), (450, 450), (30, 30)])
def test_recipe_episode_length_is_the_episode_length(steps, expected) -> None:
    """``env.max_episode_steps`` truncates exactly there, also above the scene's default (gymnasium's
    ``make`` consumes the keyword for its TimeLimit; the scene must not cut the episode earlier)."""
    from barrierflow.config import load_recipe
    from barrierflow.sim.collect import make_env

    recipe = load_recipe("qarm_table_cleanup", [f"env.max_episode_steps={steps or 0}"])
    env = make_env(recipe)
    obs, _ = env.reset(seed=0)
    hold = np.asarray(obs["agent_pos"], dtype=np.float64)
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated) and steps < 1000:
        _, _, terminated, truncated, _ = env.step(hold)
        steps += 1
    env.close()
    assert truncated and not terminated and steps == expected


@pytest.mark.parametrize("regrasps", [0, 2])
def test_so101_expert_retries_a_grasp_that_missed(regrasps) -> None:
    """The cube is moved 4 cm while the gripper closes: the expert notices at the start of the carry
    (the cube is not at the tool), opens, goes to the cube's new pose and still succeeds; an expert
    that does not retry (``max_regrasps = 0``) carries nothing and fails."""
    from barrierflow.config import load_recipe
    from barrierflow.sim.collect import make_env

    env = make_env(load_recipe("so101_pick_place", ["env.scenarios=[distractor]"]))
    base = env.unwrapped
    expert = make_expert(env)
    expert.max_regrasps = regrasps
    env.reset(seed=5)
    expert.reset()
    moved = False
    for _ in range(1000):  # the recipe's TimeLimit (360 steps) ends it
        if not moved and expert.plan and expert.plan[0].tag == "close":
            pose = base.free_pose(base.target)
            base.set_free_pose(base.target, pose[:3] + np.array([0.0, 0.04, 0.0]))
            moved = True
        _, _, terminated, truncated, info = env.step(expert.act())
        if terminated or truncated:
            break
    env.close()
    assert moved
    assert info["is_success"] is bool(regrasps)
    assert expert.regrasps == min(regrasps, 1)
