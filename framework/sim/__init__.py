"""MuJoCo worlds for the SO-101 and the QArm: robot models, scenes with unsafe regions,
gymnasium environments, scripted experts and the LeRobotDataset writer.

Importing this package registers ``barrierflow/SO101PickPlace-v0`` and
``barrierflow/QArmTableCleanup-v0`` with gymnasium and defaults ``MUJOCO_GL`` to ``egl``
(headless rendering on CPU machines) unless the user chose a backend.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import gymnasium as gym

ENV_IDS: dict[str, str] = {
    "so101_pick_place": "barrierflow/SO101PickPlace-v0",
    "qarm_table_cleanup": "barrierflow/QArmTableCleanup-v0",
}
_ENTRY_POINTS = {
    "so101_pick_place": "barrierflow.sim.envs.so101_pick_place:SO101PickPlaceEnv",
    "qarm_table_cleanup": "barrierflow.sim.envs.qarm_table_cleanup:QArmTableCleanupEnv",
}

#: episode length of each scene when ``gym.make`` is not given ``max_episode_steps``
DEFAULT_EPISODE_STEPS = {"so101_pick_place": 360, "qarm_table_cleanup": 400}
#: the scene's own step limit under gymnasium: off, gymnasium's TimeLimit wrapper owns truncation (``gym.make``
#: consumes ``max_episode_steps`` itself, so a limit above the constructor's default never reached the scene)
_NO_LIMIT = 2**31 - 1

for _task, _env_id in ENV_IDS.items():
    if _env_id not in gym.registry:
        gym.register(
            id=_env_id,
            entry_point=_ENTRY_POINTS[_task],
            max_episode_steps=DEFAULT_EPISODE_STEPS[_task],
            kwargs={"max_episode_steps": _NO_LIMIT},
            disable_env_checker=True,
        )

__all__ = ["ENV_IDS"]
