"""barrierflow: safe flow-matching robot policies (CBF-FM).

The core package: ``flow`` (the one sampler loop and its callback API), ``kinematics``
(frame positions and Jacobians), ``policies``, ``training``, ``sim``, ``evaluation`` and
``cli``. Safety methods live in :mod:`barrierflow.plugins`, which depends on the core,
never the other way round.
"""

__version__ = "0.1.0"
