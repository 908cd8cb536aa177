"""Policies the Sampler accepts, one folder a type (``native``, ``pi0``, ``pi05``, ``smolvla``,
``planner``), each registered through :mod:`barrierflow.config.policy`; the LeRobot types share
``lerobot/`` (adapter base, loading, processors, tiny variants).

Attributes are imported on first use, so reading a policy's config never imports a model.
"""

from typing import Any

__all__ = ["from_lerobot", "load_lerobot_policy"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from barrierflow.policies import lerobot

        return getattr(lerobot, name)
    raise AttributeError(f"module 'barrierflow.policies' has no attribute {name!r}")
