"""The one definition of an episode's safety outcome (EpisodeSafety) against the scene's own info."""

from __future__ import annotations

import numpy as np

from barrierflow.config import load_recipe
from barrierflow.sim.collect import make_env, run_episode
from barrierflow.sim.episode import EpisodeSafety
from barrierflow.sim.experts import make_expert


def test_episode_safety_matches_the_scene_info_step_by_step():
    """Bug it would catch: a loop that forgets the reset's h (the episode's first state) or keeps
    the last step's h instead of the minimum. Truth: the raw env's info, accumulated here."""
    env = make_env(load_recipe("so101_pick_place"), cameras=(), max_episode_steps=40)
    rng = np.random.default_rng(0)
    tracked = EpisodeSafety(env)
    _, info = tracked.reset(seed=3)
    hs, success, steps, done = [info["h_min"]], False, 0, False
    while not done:
        _, _, term, trunc, info = tracked.step(rng.uniform(env.action_space.low, env.action_space.high))
        hs.append(info["h_min"])
        success, steps, done = success or info["is_success"], steps + 1, term or trunc
    assert info["episode_safety"] == {"min_h": min(hs), "success": success, "steps": steps}
    assert steps == 40


def test_collection_summary_is_the_wrapper_outcome():
    """Collection (and bench sim, which runs the same loop) reports what EpisodeSafety measures."""
    env = make_env(load_recipe("so101_pick_place"), cameras=())
    expert = make_expert(env)
    frames, summary = run_episode(env, expert, seed=0)
    tracked = EpisodeSafety(env)
    tracked.reset(seed=0)
    expert.reset()
    info = {}
    for frame in frames:
        _, _, _, _, info = tracked.step(frame["action"])
    assert summary["frames"] == len(frames) == info["episode_safety"]["steps"]
    assert summary["h_min"] == info["episode_safety"]["min_h"]
    assert summary["success"] == info["episode_safety"]["success"]
