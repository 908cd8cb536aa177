"""``--env.type=barrierflow_so101`` / ``barrierflow_qarm``: barrierflow's MuJoCo scenes as LeRobot env types.

Observations are in the layout ``lerobot.envs.utils.preprocess_observation`` reads: ``pixels``
(one HWC uint8 image per camera → ``observation.images.<camera>``), ``agent_pos`` (measured
joints in the robot's units → ``observation.state``) and ``environment_state`` (object poses,
metres → ``observation.environment_state``); ``info["is_success"]`` is LeRobot's success signal.
The SO-101 speaks ``so101_follower``'s units (degrees, gripper 0..100), the QArm Quanser's
(radians, gripper 0.1 open .. 0.9 closed), as the robots of ``lerobot_policy_barrierflow`` do.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
from lerobot.configs import FeatureType, PolicyFeature
from lerobot.envs import EnvConfig
from lerobot.envs.utils import freeze_after_episode_end
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from lerobot_env_barrierflow.episode_log import EpisodeLog

SO101_ENV_TYPE = "barrierflow_so101"
QARM_ENV_TYPE = "barrierflow_qarm"


@dataclass(kw_only=True)
class BarrierflowArmEnv(EnvConfig):
    """A barrierflow arm scene, ``episode_length`` control steps at ``fps``.

    ``cameras`` name MuJoCo cameras of the scene (``front``, ``wrist``) rendered at
    ``observation_height`` × ``observation_width``; ``barriers`` are the zones the simulator
    measures (default: the scene's own keep-out region). ``log_path`` writes each episode's
    executed joints and barrier values (:class:`~lerobot_env_barrierflow.EpisodeLog`).
    ``sensing_latency`` (control steps) and ``state_noise`` (std of the measured joints, the robot's
    units) make the observation late and noisy as a real arm's sensors are
    (:class:`barrierflow.sim.sensing.Sensing`); the log and the barrier values stay the true state.
    """

    scene: ClassVar[str]
    robot: ClassVar[str]
    task: str | None = None
    fps: int = 30
    episode_length: int = 300
    cameras: list[str] = field(default_factory=lambda: ["front", "wrist"])
    observation_height: int = 96
    observation_width: int = 96
    barriers: list[dict[str, Any]] | None = None
    log_path: str | None = None
    sensing_latency: int = 0
    state_noise: float = 0.0

    def __post_init__(self) -> None:
        from barrierflow.sim import ENV_IDS
        from barrierflow.sim.robots import get_robot
        from barrierflow.sim.sensing import check_sensing

        check_sensing(self.sensing_latency, self.state_noise)

        if self.task is None:
            self.task = ENV_IDS[self.scene].split("/", 1)[1]
        if self.episode_length < 1:
            raise ValueError(f"env.episode_length={self.episode_length}: expected an integer >= 1")
        if self.observation_height < 4 or self.observation_width < 4:
            raise ValueError(
                f"env.observation_height/width={self.observation_height}x{self.observation_width}: expected >= 4"
            )
        robot = get_robot(self.robot)
        state_dim = len(self._env_class().env_state_names)
        self.features = {
            ACTION: PolicyFeature(type=FeatureType.ACTION, shape=(robot.dof,)),
            "agent_pos": PolicyFeature(type=FeatureType.STATE, shape=(robot.dof,)),
            "environment_state": PolicyFeature(type=FeatureType.ENV, shape=(state_dim,)),
            **{
                f"pixels/{camera}": PolicyFeature(
                    type=FeatureType.VISUAL, shape=(self.observation_height, self.observation_width, 3)
                )
                for camera in self.cameras
            },
        }
        self.features_map = {
            ACTION: ACTION,
            "agent_pos": OBS_STATE,
            "environment_state": OBS_ENV_STATE,
            **{f"pixels/{camera}": f"{OBS_IMAGES}.{camera}" for camera in self.cameras},
        }

    @classmethod
    def _env_class(cls) -> type:
        from barrierflow.sim.envs.qarm_table_cleanup import QArmTableCleanupEnv
        from barrierflow.sim.envs.so101_pick_place import SO101PickPlaceEnv

        return {"so101_pick_place": SO101PickPlaceEnv, "qarm_table_cleanup": QArmTableCleanupEnv}[cls.scene]

    @property
    def package_name(self) -> str:
        """The module whose import registers the gymnasium ids."""
        return "barrierflow.sim"

    @property
    def gym_id(self) -> str:
        return f"barrierflow/{self.task}"

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        return {
            "fps": self.fps,
            "cameras": tuple(self.cameras),
            "image_size": (self.observation_height, self.observation_width),
            "max_episode_steps": self.episode_length,
            "barriers": self.barriers,
            "render_mode": "rgb_array",
        }

    def create_envs(self, n_envs: int, use_async_envs: bool = False) -> dict[str, dict[int, gym.vector.VectorEnv]]:
        """``{type: {0: VectorEnv}}`` of ``n_envs`` scenes; each frozen after its episode ends, as LeRobot's suites."""
        from gymnasium.vector import AutoresetMode

        import barrierflow.sim  # noqa: F401  (registers the gymnasium ids)

        if self.gym_id not in gym.registry:
            raise ValueError(f"env.task={self.task!r}: no gymnasium id {self.gym_id!r}; expected {self.scene}'s")
        factories = [freeze_after_episode_end(self._factory(i, n_envs)) for i in range(n_envs)]
        if use_async_envs and n_envs > 1:
            vec = gym.vector.AsyncVectorEnv(factories, autoreset_mode=AutoresetMode.SAME_STEP, context="forkserver")
        else:
            vec = gym.vector.SyncVectorEnv(factories, autoreset_mode=AutoresetMode.SAME_STEP)
        return {self.type: {0: vec}}

    def _factory(self, index: int, n_envs: int) -> Any:
        def make() -> gym.Env:
            env = gym.make(self.gym_id, disable_env_checker=self.disable_env_checker, **self.gym_kwargs)
            if self.log_path:
                path = Path(self.log_path)
                env = EpisodeLog(env, path if n_envs == 1 else path.with_stem(f"{path.stem}.env{index}"))
            if self.sensing_latency or self.state_noise:
                from barrierflow.sim.sensing import Sensing

                env = Sensing(env, self.sensing_latency, self.state_noise)
            return env

        return make


@EnvConfig.register_subclass(SO101_ENV_TYPE)
@dataclass(kw_only=True)
class BarrierflowSO101Env(BarrierflowArmEnv):
    """The SO-101 pick-and-place scene (``scenarios``: ``delayed`` and/or ``distractor``, drawn per episode)."""

    scene: ClassVar[str] = "so101_pick_place"
    robot: ClassVar[str] = "so101"
    episode_length: int = 360
    scenarios: list[str] = field(default_factory=lambda: ["delayed", "distractor"])

    @property
    def gym_kwargs(self) -> dict[str, Any]:
        return {**super().gym_kwargs, "scenarios": tuple(self.scenarios)}


@EnvConfig.register_subclass(QARM_ENV_TYPE)
@dataclass(kw_only=True)
class BarrierflowQArmEnv(BarrierflowArmEnv):
    """The QArm table-cleanup scene (a wall in front of the arm)."""

    scene: ClassVar[str] = "qarm_table_cleanup"
    robot: ClassVar[str] = "qarm"
    episode_length: int = 400

