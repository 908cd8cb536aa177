"""Per-episode safety record of one environment: executed joints, MuJoCo's barrier values, success.

LeRobot's ``eval_info.json`` keeps reward and success per episode; this wrapper adds what the
barriers measured (``info["h"]``, from MuJoCo's site positions after physics) so a safe policy's
evaluation can be audited step by step. The episode's outcome (``min_h`` from reset on, success,
steps) is barrierflow's one definition, :class:`barrierflow.sim.episode.EpisodeSafety`. Written
atomically (temp file, ``os.replace``) on close.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from barrierflow.sim.episode import EpisodeSafety


class EpisodeLog(gym.Wrapper):
    """Record every step's measured joints and barrier values; ``close`` writes them to ``path``."""

    def __init__(self, env: gym.Env, path: str | Path) -> None:
        super().__init__(EpisodeSafety(env))
        self.path = Path(path)
        self.episodes: list[dict[str, Any]] = []

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict]:
        obs, info = self.env.reset(seed=seed, options=options)
        self.episodes.append({"seed": seed, **self.env.stats, "joints": [], "h": []})
        return obs, info

    def step(self, action: np.ndarray) -> tuple[Any, float, bool, bool, dict]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        episode = self.episodes[-1]
        episode.update(self.env.stats)
        episode["joints"].append(self.env.unwrapped.agent_pos().tolist())
        episode["h"].append(dict(info["h"]))
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """Write the episodes that took at least one step, then close the environment."""
        self.write()
        super().close()

    def write(self) -> None:
        """``{"joint_names", "episodes": [{seed, steps, success, min_h, joints, h}]}`` at ``path``, atomically."""
        robot = self.env.unwrapped.robot
        payload = {
            "joint_names": list(robot.names),
            "episodes": [episode for episode in self.episodes if episode["steps"] > 0],
        }
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile("w", dir=self.path.parent, delete=False, suffix=".tmp") as f:
            json.dump(payload, f)
        os.replace(f.name, self.path)
