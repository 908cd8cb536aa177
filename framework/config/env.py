"""The ``env`` and ``dataset`` sections of a recipe: which simulated scene, and how
``barrierflow collect`` writes its LeRobotDataset."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from barrierflow.config.base import ConfigError

#: scene name -> robot it uses (the scenes of :mod:`barrierflow.sim`)
SCENES: dict[str, str] = {"so101_pick_place": "so101", "qarm_table_cleanup": "qarm", "maze2d": "point"}


@dataclass
class EnvConfig:
    """A simulated scene. ``task`` names a barrierflow scene (``so101_pick_place``,
    ``qarm_table_cleanup``); other gymnasium envs can be named by ``id`` with ``kwargs``."""

    robot: str = ""
    task: str = ""
    id: str = ""
    fps: int = 30
    substeps: int = 16
    image_size: tuple[int, int] = (96, 96)
    cameras: list[str] = field(default_factory=lambda: ["front", "wrist"])
    max_episode_steps: int = 0  # 0: the scene's default
    scenarios: list[str] = field(default_factory=list)  # so101_pick_place: delayed, distractor
    move_delay_s: float = 0.8  # so101_pick_place, delayed: when the target is moved out
    # What the policy and the filters see (barrierflow.sim.sensing; the safety metric stays MuJoCo's true state):
    sensing_latency: int = 0  # control steps the whole observation lags behind the simulator
    state_noise: float = 0.0  # std of Gaussian noise on the measured joint state (action units), seeded per episode
    kwargs: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        """Known robot and scene, matching each other; positive rates and sizes; sensing in range."""
        robots = sorted(set(SCENES.values()))
        if self.robot and self.robot not in robots:
            raise ConfigError(f"env.robot={self.robot!r}: unknown robot; known robots: {robots}")
        if self.task:
            if self.task not in SCENES:
                raise ConfigError(
                    f"env.task={self.task!r}: unknown task; known tasks: {sorted(SCENES)}"
                )
            if self.robot and SCENES[self.task] != self.robot:
                raise ConfigError(
                    f"env.task={self.task!r} uses robot {SCENES[self.task]!r}, "
                    f"but env.robot={self.robot!r}"
                )
        if self.fps <= 0 or self.substeps <= 0:
            raise ConfigError(f"env.fps={self.fps}, env.substeps={self.substeps}: must be > 0")
        if min(self.image_size) < 8 or max(self.image_size) > 1024:
            raise ConfigError(f"env.image_size={list(self.image_size)}: expected 8..1024 pixels")
        if self.max_episode_steps < 0:
            raise ConfigError(f"env.max_episode_steps={self.max_episode_steps}: must be >= 0")
        from barrierflow.sim.sensing import check_sensing

        try:
            check_sensing(self.sensing_latency, self.state_noise)
        except ValueError as err:
            raise ConfigError(str(err)) from None

    def env_kwargs(self, barriers: list[dict[str, Any]] | None = None) -> dict[str, Any]:
        """Constructor keyword arguments of the scene's gymnasium environment."""
        kw: dict[str, Any] = {
            "fps": self.fps,
            "substeps": self.substeps,
            "image_size": tuple(self.image_size),
            "cameras": tuple(self.cameras),
            **self.kwargs,
        }
        if self.max_episode_steps:
            kw["max_episode_steps"] = self.max_episode_steps
        if barriers is not None:
            kw["barriers"] = barriers
        if self.task == "so101_pick_place":
            kw["move_delay_s"] = self.move_delay_s
            if self.scenarios:
                kw["scenarios"] = tuple(self.scenarios)
        elif self.scenarios:
            raise ConfigError(
                f"env.scenarios: only so101_pick_place has scenarios, not {self.task!r}"
            )
        return kw


@dataclass
class DatasetConfig:
    """Where and how ``barrierflow collect`` writes a LeRobotDataset v3."""

    repo_id: str = ""
    episodes: int = 50
    seed: int = 0  # episode i uses seed + i
    use_videos: bool = False  # False: PNG image features; True: MP4 (needs an encoder)
    image_writer_threads: int = 4
    environment_state: bool = True  # write observation.environment_state (object poses)
    # States a deployed policy visits, with the expert's labels (the recorded action is always the
    # expert's own command; only what the arm executes changes, see barrierflow.sim.perturb):
    filtered_fraction: float = 0.0  # share of episodes whose commands a safety filter executes
    filter: str = "e2e_cbf"  # which: e2e_cbf (each command) or cbf_fm (the expert's upcoming chunk)
    action_noise: float = 0.0  # DART: std of a slowly varying offset on the executed arm joints (action units)
    action_noise_tau: float = 0.3  # seconds: the offset's correlation time

    def validate(self) -> None:
        """A ``user/name`` repo id (when given), a positive episode count, a seed >= 0, perturbations in range."""
        if self.repo_id and self.repo_id.count("/") != 1:
            raise ConfigError(f"dataset.repo_id={self.repo_id!r}: expected 'user/name'")
        if self.episodes <= 0:
            raise ConfigError(f"dataset.episodes={self.episodes}: must be > 0")
        if self.seed < 0:
            raise ConfigError(f"dataset.seed={self.seed}: expected an integer >= 0 (episode i uses seed + i)")
        if self.image_writer_threads < 0:
            raise ConfigError(f"dataset.image_writer_threads={self.image_writer_threads}: >= 0")
        if not 0.0 <= self.filtered_fraction <= 1.0:
            raise ConfigError(f"dataset.filtered_fraction={self.filtered_fraction}: expected a share in [0, 1]")
        if self.filter not in ("e2e_cbf", "cbf_fm"):
            raise ConfigError(f"dataset.filter={self.filter!r}: expected 'e2e_cbf' or 'cbf_fm'")
        if self.action_noise < 0.0:
            raise ConfigError(f"dataset.action_noise={self.action_noise}: expected a std >= 0 (action units)")
        if self.action_noise_tau <= 0.0:
            raise ConfigError(f"dataset.action_noise_tau={self.action_noise_tau}: expected seconds > 0")
