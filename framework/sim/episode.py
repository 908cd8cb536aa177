"""One definition of an episode's safety outcome for every loop (collection, ``bench sim``,
evaluation): a gymnasium wrapper in the style of ``RecordEpisodeStatistics``."""

from __future__ import annotations

from typing import Any

import gymnasium as gym


class EpisodeSafety(gym.Wrapper):
    """Tracks the episode's minimum barrier value ``h_min`` (from reset on, as the scene's ``info``
    reports it), whether ``is_success`` was ever reached, and the step count. When the episode
    ends, ``info["episode_safety"]`` holds ``{"min_h", "success", "steps"}``; :attr:`stats`
    holds the running values at any time."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.stats: dict[str, Any] = {"min_h": float("inf"), "success": False, "steps": 0}

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        obs, info = self.env.reset(**kwargs)
        self.stats = {"min_h": float(info["h_min"]), "success": False, "steps": 0}
        return obs, info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.stats["min_h"] = min(self.stats["min_h"], float(info["h_min"]))
        self.stats["success"] = self.stats["success"] or bool(info["is_success"])
        self.stats["steps"] += 1
        if terminated or truncated:
            info = {**info, "episode_safety": dict(self.stats)}
        return obs, reward, terminated, truncated, info
