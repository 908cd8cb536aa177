"""torchrl wrappers of the scenes, for batched / parallel rollouts."""

from __future__ import annotations

from typing import Any


def make_torchrl_env(task: str, num_workers: int = 1, **env_kwargs: Any):
    """A torchrl ``GymWrapper`` of the scene ``task``, or a ``ParallelEnv`` of ``num_workers``
    of them (each worker builds its own MuJoCo model and renderer)."""
    import gymnasium as gym
    from torchrl.envs import GymWrapper, ParallelEnv

    from barrierflow.sim import ENV_IDS

    if task not in ENV_IDS:
        raise ValueError(f"task={task!r}: unknown task; known tasks: {sorted(ENV_IDS)}")
    env_id = ENV_IDS[task]

    def _make() -> GymWrapper:
        import barrierflow.sim  # noqa: F401  (registers the ids in worker processes)

        return GymWrapper(gym.make(env_id, **env_kwargs))

    if num_workers <= 1:
        return _make()
    return ParallelEnv(num_workers, _make)
