"""The one place that works around pytorch-kinematics 0.10's MJCF parser quirks.

With mujoco >= 3.12, ``m.joint(i).type[0]`` is a plain numpy integer while
``pytorch_kinematics.mjcf.JOINT_TYPE_MAP`` is keyed by ``mujoco.mjtJoint`` members, so the
parser raises ``KeyError``. We add the integer keys. ``upstream_joint_type_bug_present``
lets a test notice when the upstream fix lands, so this module can then be deleted.
"""

from __future__ import annotations

import mujoco
import numpy as np
from pytorch_kinematics import mjcf as _pk_mjcf

_ORIGINAL = dict(_pk_mjcf.JOINT_TYPE_MAP)


def upstream_joint_type_bug_present() -> bool:
    """True while upstream's map cannot be indexed by the integer joint type MuJoCo returns."""
    probe = np.array([int(mujoco.mjtJoint.mjJNT_HINGE)], dtype=np.int32)[0]
    return probe not in _ORIGINAL


def patch_joint_type_map() -> None:
    """Make ``JOINT_TYPE_MAP`` accept integer joint types (idempotent)."""
    # Enum keys compare equal to ints but not to numpy ints: rebuild with plain int keys.
    _pk_mjcf.JOINT_TYPE_MAP = {int(key): value for key, value in _pk_mjcf.JOINT_TYPE_MAP.items()}


patch_joint_type_map()

build_chain_recurse = _pk_mjcf._build_chain_recurse
