"""Receding horizon in the closed loop: a fresh chunk every ``n_action_steps``, its first
actions executed in order (the recipes run 5 of 10); batched, every env re-plans on the same
steps in one call and a finished episode drops out."""

from __future__ import annotations

import math

import torch

from barrierflow.config import load_recipe
from barrierflow.evaluation import Safety
from barrierflow.evaluation.rollout import run_episode, run_episodes
from barrierflow.flow import ActionSpace
from barrierflow.sim.collect import make_env

H, STEP = 10, 0.5  # waypoint h of a chunk = the state at planning time + h·STEP on the gripper


class MarkedChunks:
    """A FlowPolicy whose chunk is known in closed form: v = (x₁ − z)/(1 − τ) lands Euler on x₁."""

    def __init__(self, dof: int) -> None:
        self.chunk_shape = (H, dof)
        self.action_space = ActionSpace(torch.ones(dof, dtype=torch.float64), torch.zeros(dof, dtype=torch.float64))

    def condition(self, observation):
        x1 = observation["observation.state"].double()[:, None].repeat(1, H, 1)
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


def test_batched_envs_replan_together_and_drop_out_when_done():
    recipe = load_recipe("so101_pick_place")
    lengths, k = (12, 7), 5
    envs = [make_env(recipe, cameras=(), max_episode_steps=n) for n in lengths]
    policy = MarkedChunks(envs[0].unwrapped.robot.dof)
    executed: list[list[float]] = [[], []]
    for env, log in zip(envs, executed, strict=True):
        def recording_step(action, step=env.step, log=log):
            log.append(float(action[-1]))
            return step(action)

        env.step = recording_step
    planned: list[list[float]] = []  # per planning call, each env's gripper state
    original = policy.condition

    def recording_condition(observation):
        planned.append(observation["observation.state"][:, -1].tolist())
        return original(observation)

    policy.condition = recording_condition
    results = list(run_episodes(envs, policy, [0, 1], "none", Safety([]), n_action_steps=k, steps=4))
    assert [r.seed for r in results] == [1, 0]  # in the order the episodes end
    assert [len(p) for p in planned] == [2, 2, 1]  # one call per re-planning step; env 1 ended at step 7
    assert [r.steps for r in results] == [7, 12] and [r.chunks for r in results] == [2, 3]
    for i, log in enumerate(executed):
        plans = [p[i] for p in planned if len(p) > i]
        assert [round((a - plans[j // k]) / STEP) for j, a in enumerate(log)] == [j % k for j in range(len(log))]
