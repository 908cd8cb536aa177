"""What a real arm's sensors report: a late, noisy observation (hardware effects the exact sim lacks).

A servo bus reads the joints back a few frames late and with noise, and a camera's object poses
arrive late too. :class:`Sensing` returns, at control step t, the scene's whole observation of step
max(t − latency, 0) (joint state, object poses and camera images of the same instant), with
independent Gaussian noise of std ``noise`` (action units) on every joint of its ``agent_pos``,
drawn when that frame was measured. ``info`` (the barrier values, success) is the simulator's own,
so the safety metric stays MuJoCo's true state. ``env.sensing_latency`` and ``env.state_noise`` of a
recipe turn it on (:func:`barrierflow.sim.collect.make_env`).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

#: the noise generator of episode ``seed`` is ``default_rng((seed, NOISE_STREAM))``: a stream of its own,
#: independent of the scene's ``default_rng(seed)`` that places the objects
NOISE_STREAM = 0x5E45


def check_sensing(latency: object, noise: object) -> None:
    """Raise a ValueError naming ``env.sensing_latency`` or ``env.state_noise`` when it is out of range."""
    if isinstance(latency, bool) or not isinstance(latency, int) or latency < 0:
        raise ValueError(f"env.sensing_latency={latency!r}: expected an integer number of control steps >= 0")
    if isinstance(noise, bool) or not isinstance(noise, int | float) or not math.isfinite(noise) or noise < 0:
        raise ValueError(f"env.state_noise={noise!r}: expected a finite std >= 0 (action units)")


class Sensing(gym.Wrapper):
    """Delays every observation by ``latency`` control steps and adds Gaussian noise of std ``noise``
    to its ``agent_pos``; the noise is seeded by the episode seed given to :meth:`reset` (a reset
    without a seed continues the generator, as gymnasium's own ``np_random`` does)."""

    def __init__(self, env: gym.Env, latency: int = 0, noise: float = 0.0) -> None:
        super().__init__(env)
        check_sensing(latency, noise)
        self.latency, self.noise = latency, float(noise)
        self._rng = np.random.default_rng()
        self._frames: deque[dict[str, Any]] = deque(maxlen=latency + 1)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        """Reset the scene; until ``latency`` steps have passed, the reset frame is the newest measurement."""
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            self._rng = np.random.default_rng((seed, NOISE_STREAM))
        self._frames.clear()
        self._frames.extend([self._measure(obs)] * (self.latency + 1))
        return self._frames[0], info

    def step(self, action: Any) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        """Step the scene; return the observation measured ``latency`` steps ago and the true ``info``."""
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._frames.append(self._measure(obs))
        return self._frames[0], reward, terminated, truncated, info

    def _measure(self, obs: dict[str, Any]) -> dict[str, Any]:
        """One frame as the sensors read it: ``agent_pos`` plus this frame's noise draw."""
        if not self.noise:
            return obs
        pos = np.asarray(obs["agent_pos"])
        noisy = pos + self._rng.normal(0.0, self.noise, pos.shape)
        return {**obs, "agent_pos": noisy.astype(pos.dtype)}
