"""Barrier functions on robot frames."""

from barrierflow.plugins.barriers.base import Barrier
from barrierflow.plugins.barriers.sphere import SphereBarrier
from barrierflow.plugins.barriers.wall import WallBarrier

__all__ = ["Barrier", "SphereBarrier", "WallBarrier"]
