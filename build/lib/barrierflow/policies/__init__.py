"""Policies the Sampler accepts, one folder a type (``native``, ``lerobot`` for π0/π0.5/SmolVLA,
``planner``), each registered through :mod:`barrierflow.config.policy`.

Attributes are imported on first use, so reading a policy's config never imports a model.
"""

from typing import Any

__all__ = ["from_lerobot", "load_lerobot_policy"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from barrierflow.policies import lerobot

        return getattr(lerobot, name)
    raise AttributeError(f"module 'barrierflow.policies' has no attribute {name!r}")
