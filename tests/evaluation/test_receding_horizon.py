"""Receding horizon in the closed loop: a fresh chunk every ``n_action_steps``, its first
actions executed in order (the recipes run 5 of 10)."""

from __future__ import annotations

import math

import torch

from barrierflow.config import load_recipe
from barrierflow.evaluation import Safety
from barrierflow.evaluation.rollout import run_episode
from barrierflow.flow import ActionSpace
from barrierflow.sim.collect import make_env

H, STEP = 10, 0.5  # waypoint h of a chunk = the state at planning time + h·STEP on the gripper


class MarkedChunks:
    """A FlowPolicy whose chunk is known in closed form: v = (x₁ − z)/(1 − τ) lands Euler on x₁."""

    def __init__(self, dof: int) -> None:
        self.chunk_shape = (H, dof)
        self.action_space = ActionSpace(torch.ones(dof, dtype=torch.float64), torch.zeros(dof, dtype=torch.float64))

    def condition(self, observation):
        x1 = observation["observation.state"].double().reshape(1, 1, -1).repeat(1, H, 1)
        x1[..., -1] += STEP * torch.arange(H, dtype=torch.float64)
        return x1

    def velocity(self, z, tau, x1):
        return (x1 - z) / (1 - tau).clamp_min(1e-9)[:, None, None]


def test_executes_the_first_n_action_steps_of_each_chunk():
    recipe = load_recipe("so101_pick_place")
    assert recipe.policy.n_action_steps is not None and recipe.policy.n_action_steps < recipe.policy.chunk_size
    env = make_env(recipe, cameras=(), max_episode_steps=12)
    policy = MarkedChunks(env.unwrapped.robot.dof)
    planned, executed = [], []
    step = env.step

    def recording_step(action):
        executed.append(float(action[-1]))
        return step(action)

    env.step = recording_step
    original = policy.condition

    def recording_condition(observation):
        planned.append(float(observation["observation.state"][0, -1]))  # a batch of one
        return original(observation)

    policy.condition = recording_condition
    k = 5
    result = run_episode(env, policy, seed=0, mode="none", safety=Safety([]), n_action_steps=k, steps=4)
    assert result.steps == 12 and result.chunks == math.ceil(12 / k) == len(planned)
    index = [round((a - planned[i // k]) / STEP) for i, a in enumerate(executed)]
    assert index == [i % k for i in range(12)]
