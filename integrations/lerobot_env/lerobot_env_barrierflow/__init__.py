"""LeRobot env plugin for barrierflow: ``--env.type=barrierflow_so101`` / ``barrierflow_qarm`` in ``lerobot-eval``.

LeRobot's scripts import this distribution by name (``register_third_party_plugins``); importing
it registers both :class:`lerobot.envs.EnvConfig` subclasses. The gymnasium environments are
barrierflow's own (``barrierflow/SO101PickPlace-v0``, ``barrierflow/QArmTableCleanup-v0``).
"""

from lerobot_env_barrierflow.configs import QARM_ENV_TYPE, SO101_ENV_TYPE, BarrierflowQArmEnv, BarrierflowSO101Env
from lerobot_env_barrierflow.episode_log import EpisodeLog

__all__ = ["QARM_ENV_TYPE", "SO101_ENV_TYPE", "BarrierflowQArmEnv", "BarrierflowSO101Env", "EpisodeLog"]
