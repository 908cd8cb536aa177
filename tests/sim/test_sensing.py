"""Sensing latency and state noise (``env.sensing_latency``, ``env.state_noise``): what the policy sees
against MuJoCo's own state, read from ``env.unwrapped.data``; the safety metric stays the true state."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from barrierflow.config import ConfigError, load_recipe
from barrierflow.evaluation import Safety
from barrierflow.evaluation.rollout import run_episode
from barrierflow.evaluation.runner import EvalSpec
from barrierflow.evaluation.worlds import build_world
from barrierflow.flow import ActionSpace
from barrierflow.sim.collect import make_env
from barrierflow.sim.sensing import Sensing

SCENES = ("so101_pick_place", "qarm_table_cleanup")


def _true_arm(env) -> np.ndarray:
    """The arm joints in the robot's action units, straight from MuJoCo's qpos (degrees or radians)."""
    base = env.unwrapped
    q = np.array([base.data.qpos[base.model.joint(j).qposadr[0]] for j in base.robot.joints])
    return np.degrees(q) if base.robot.units == "deg" else q


def _sweep(env, t: int) -> np.ndarray:
    """A joint target that keeps every arm joint moving (so each frame's state differs from the last)."""
    rest = np.asarray(env.unwrapped.robot.rest, dtype=np.float64)
    amplitude = 30.0 if env.unwrapped.robot.units == "deg" else 0.5
    target = rest.copy()
    target[:-1] += amplitude * np.sin(0.3 * t + np.arange(len(rest) - 1))
    return target


def _drive(env, steps: int, seed: int = 3) -> tuple[list[dict], list[np.ndarray], list[np.ndarray], list[float]]:
    """Per frame 0..steps: the observation, and MuJoCo's arm joints, object poses and min h at that frame."""
    obs, _ = env.reset(seed=seed)
    seen, arm, objects = [obs], [_true_arm(env)], [env.unwrapped.environment_state()]
    h = [min(env.unwrapped.barrier_values().values())]
    for t in range(steps):
        obs, _, _, _, info = env.step(_sweep(env, t))
        assert info["h_min"] == min(env.unwrapped.barrier_values().values())  # info is MuJoCo's now, not late
        seen.append(obs)
        arm.append(_true_arm(env))
        objects.append(env.unwrapped.environment_state())
        h.append(info["h_min"])
    return seen, arm, objects, h


@pytest.mark.parametrize("scene", SCENES)
@pytest.mark.parametrize("latency", [1, 3])
def test_measured_state_is_mujocos_state_latency_frames_ago(scene: str, latency: int) -> None:
    env = make_env(load_recipe(scene, [f"env.sensing_latency={latency}"]), cameras=())
    seen, arm, objects, _ = _drive(env, 25)
    for t, obs in enumerate(seen):
        lag = max(t - latency, 0)
        np.testing.assert_allclose(obs["agent_pos"][:-1], arm[lag], rtol=1e-6, atol=1e-4)
        np.testing.assert_array_equal(obs["environment_state"], objects[lag])  # object poses of the same instant
        if t > latency:
            assert np.abs(obs["agent_pos"][:-1] - arm[t]).max() > 0.01  # not the current state


def test_state_noise_has_the_requested_std_and_is_reproducible_per_seed() -> None:
    std = 0.5  # degrees
    recipe = load_recipe("so101_pick_place", [f"env.state_noise={std}"])
    env = make_env(recipe, cameras=())
    seen, arm, objects, h = _drive(env, 300)
    noise = np.stack([o["agent_pos"][:-1] for o in seen]) - np.stack(arm)  # arm joints, vs MuJoCo's qpos
    assert noise.size == 301 * 5
    assert abs(noise.std() - std) < 0.05 * std  # the std's own sampling error is ~1.8 %
    assert abs(noise.mean()) < 0.1 * std
    assert np.abs(np.corrcoef(noise[1:].ravel(), noise[:-1].ravel())[0, 1]) < 0.1  # a fresh draw every frame
    gripper = np.stack([o["agent_pos"][-1] for o in seen]) - np.array([env.unwrapped.agent_pos()[-1]] * 301)
    assert gripper.std() > 0.5 * std  # the gripper's read-back is noisy too (it holds still here)

    again, *_ = _drive(make_env(recipe, cameras=()), 300)
    other, *_ = _drive(make_env(recipe, cameras=()), 300, seed=4)
    _, arm_clean, objects_clean, h_clean = _drive(make_env(load_recipe("so101_pick_place"), cameras=()), 300)
    np.testing.assert_array_equal(np.stack([o["agent_pos"] for o in seen]), np.stack([o["agent_pos"] for o in again]))
    assert np.abs(seen[1]["agent_pos"] - other[1]["agent_pos"]).min() > 0  # another seed, other draws
    # the noise has a stream of its own: the scene (object placement, physics, h) is the noise-free one
    np.testing.assert_array_equal(np.stack(arm), np.stack(arm_clean))
    np.testing.assert_array_equal(np.stack(objects), np.stack(objects_clean))
    assert h == h_clean


@pytest.mark.parametrize(
    ("override", "key"),
    [
        ("env.sensing_latency=-1", "env.sensing_latency"),
        ("env.sensing_latency=1.5", "env.sensing_latency"),
        ("env.sensing_latency=true", "env.sensing_latency"),
        ("env.state_noise=.nan", "env.state_noise"),
        ("env.state_noise=.inf", "env.state_noise"),
        ("env.state_noise=-0.1", "env.state_noise"),
    ],
)
def test_invalid_sensing_values_raise_naming_the_key(override: str, key: str) -> None:
    with pytest.raises(ConfigError, match=key) as err:
        load_recipe("so101_pick_place", [override])
    assert isinstance(err.value, ValueError)


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [({"latency": -2}, "sensing_latency"), ({"latency": 2.0}, "sensing_latency"),
     ({"noise": math.nan}, "state_noise"), ({"noise": -1.0}, "state_noise")],
)
def test_the_wrapper_rejects_invalid_values_itself(kwargs: dict, key: str) -> None:
    env = make_env(load_recipe("qarm_table_cleanup"), cameras=())
    with pytest.raises(ValueError, match=key):
        Sensing(env, **kwargs)


def test_the_override_reaches_the_eval_world() -> None:
    """``--set env.sensing_latency=2`` survives the spec a worker rebuilds the recipe from."""
    from barrierflow.config import to_dict

    recipe = load_recipe("so101_pick_place", ["env.sensing_latency=2", "env.state_noise=0.25"])
    world = build_world(EvalSpec(to_dict(recipe), "unused").typed_recipe)
    assert isinstance(world.env, Sensing)
    assert (world.env.latency, world.env.noise) == (2, 0.25)
    world.close()
    default = build_world(load_recipe("so101_pick_place"))
    assert not isinstance(default.env, Sensing)  # defaults: the scene as it always was
    default.close()


class RampFromPlannedState:
    """A FlowPolicy whose chunk walks every joint away from the state it was planned from by ``STEP`` per
    waypoint (Euler lands on it exactly), recording each planned-from state."""

    STEP = 1.5

    def __init__(self, dof: int, chunk: int) -> None:
        self.chunk_shape = (chunk, dof)
        self.action_space = ActionSpace(torch.ones(dof, dtype=torch.float64), torch.zeros(dof, dtype=torch.float64))
        self.planned: list[np.ndarray] = []

    def condition(self, observation):
        state = observation["observation.state"].double()
        self.planned.append(state[0].numpy().copy())
        ramp = self.STEP * torch.arange(1, self.chunk_shape[0] + 1, dtype=torch.float64)
        return state[:, None] + ramp[None, :, None]

    def velocity(self, z, tau, x1):
        return (x1 - z) / (1 - tau).clamp_min(1e-9)[:, None, None]


def test_in_closed_loop_the_policy_plans_from_the_late_state_and_metrics_stay_true() -> None:
    latency, k, steps = 2, 4, 24
    env = make_env(load_recipe("so101_pick_place", [f"env.sensing_latency={latency}"]),
                   cameras=(), max_episode_steps=steps)
    policy = RampFromPlannedState(env.unwrapped.robot.dof, chunk=2 * k)
    true_q: list[np.ndarray] = []
    true_h: list[float] = []
    executed: list[np.ndarray] = []
    reset, step = env.reset, env.step

    def recording_reset(**kw):
        out = reset(**kw)
        true_q.append(env.unwrapped.agent_pos().astype(np.float64))
        true_h.append(min(env.unwrapped.barrier_values().values()))
        return out

    def recording_step(action):
        out = step(action)
        executed.append(np.clip(action, env.action_space.low, env.action_space.high))
        true_q.append(env.unwrapped.agent_pos().astype(np.float64))
        true_h.append(min(env.unwrapped.barrier_values().values()))
        return out

    env.reset, env.step = recording_reset, recording_step
    result = run_episode(env, policy, seed=5, mode="none", safety=Safety([]), n_action_steps=k, steps=4)
    assert result.steps == steps and len(policy.planned) == steps // k
    for i, planned in enumerate(policy.planned):  # planned at step i·k from frame i·k − latency
        np.testing.assert_array_equal(planned, true_q[max(i * k - latency, 0)])
        if i:
            assert np.abs(planned - true_q[i * k]).max() > 0.5  # the arm has moved on since
    assert result.h == true_h and result.min_h == min(true_h)
    joint_error = np.abs(np.stack(executed) - np.stack(true_q[1:]))[:, :-1].max()  # against MuJoCo's q
    assert result.max_joint_tracking_error == joint_error
