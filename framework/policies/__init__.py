"""Policies the Sampler accepts: LeRobot adapters (π0, π0.5, SmolVLA)."""

from barrierflow.policies.lerobot import from_lerobot, load_lerobot_policy

__all__ = ["from_lerobot", "load_lerobot_policy"]
