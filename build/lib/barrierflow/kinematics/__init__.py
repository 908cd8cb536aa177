"""Kinematics: batched frame positions and Jacobians for ``(B, H, n)`` joint arrays."""

from barrierflow.kinematics.base import Kinematics
from barrierflow.kinematics.chain import ChainKinematics
from barrierflow.kinematics.point import PointKinematics

__all__ = ["ChainKinematics", "Kinematics", "PointKinematics"]
