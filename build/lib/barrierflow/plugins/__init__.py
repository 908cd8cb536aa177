"""Safety plugins for barrierflow's sampler: barriers, QP terms and safety callbacks.

Plugins depend on the core's callback API (:mod:`barrierflow.flow`); the core finds them
through the ``barrierflow.plugins`` entry-point group, never by importing this package.
"""

from barrierflow.plugins.aggregate import chunk_barrier, chunk_barrier_value
from barrierflow.plugins.barriers import Barrier, SphereBarrier, WallBarrier
from barrierflow.plugins.cbf_fm import CBFFM
from barrierflow.plugins.e2e_cbf import E2ECBF, FilteredActionQueue
from barrierflow.plugins.terms import Smoothing, VelocityBox

__all__ = [
    "CBFFM",
    "E2ECBF",
    "Barrier",
    "FilteredActionQueue",
    "Smoothing",
    "SphereBarrier",
    "VelocityBox",
    "WallBarrier",
    "chunk_barrier",
    "chunk_barrier_value",
]
