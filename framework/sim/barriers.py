"""Barrier values measured by the simulator from MuJoCo's own site positions.

Deliberately independent of :mod:`barrierflow.plugins`: the plugins compute h(q) from
pytorch-kinematics for the sampler; these read ``data.site_xpos`` after physics, so safety is
measured by the simulator. Specs use the recipe's ``safety.barriers`` form. A barrier type of a
third-party plugin (one the simulator has no formula of its own for) is measured by its own
``h_task`` on the simulator's site position: the kinematics stay MuJoCo's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np


@dataclass(frozen=True)
class SimBarrier:
    """One barrier on a site: sphere ``h = ||p - c||^2 - r^2``, wall ``h = <n, p> - d``, or a plugin's own
    ``h_task`` (``task_h``)."""

    name: str
    kind: str
    frame: str
    center: np.ndarray | None = None
    radius: float = 0.0
    normal: np.ndarray | None = None
    offset: float = 0.0
    task_h: Callable[[np.ndarray], float] | None = None

    def h(self, p: np.ndarray) -> float:
        """Barrier value at world position ``p`` (>= 0 is safe)."""
        if self.task_h is not None:
            return self.task_h(p)
        if self.kind == "sphere":
            diff = p - self.center
            return float(diff @ diff - self.radius**2)
        return float(self.normal @ p - self.offset)


#: unit of h per barrier kind, positions in metres: a sphere's squared distance, a wall's distance
H_UNITS = {"sphere": "m²", "wall": "m"}


def h_unit(barriers: list[SimBarrier]) -> str | None:
    """The unit of the simulator's min h over ``barriers``: the kinds' common unit, None when they differ or one is
    a plugin's (whose unit the simulator does not know)."""
    units = {H_UNITS.get(b.kind) for b in barriers}
    return units.pop() if len(units) == 1 else None


def parse_barriers(specs: list[dict[str, Any]], model: mujoco.MjModel) -> list[SimBarrier]:
    """Barriers from recipe specs; each ``frame`` must be a site of ``model``."""
    out = []
    sites = {model.site(i).name for i in range(model.nsite)}
    for i, spec in enumerate(specs):
        kind = spec.get("type")
        frame = spec.get("frame")
        where = f"barriers[{i}]"
        if frame not in sites:
            raise ValueError(
                f"{where}.frame={frame!r}: not a site of the scene; sites: {sorted(sites)}"
            )
        name = spec.get("name", f"{kind}_{i}")
        if kind == "sphere":
            center = np.asarray(spec["center"], dtype=np.float64)
            radius = float(spec["radius"])
            if center.shape != (3,) or radius <= 0:
                raise ValueError(
                    f"{where}: sphere needs center [x, y, z] and radius > 0, got {spec}"
                )
            out.append(SimBarrier(name, "sphere", frame, center=center, radius=radius))
        elif kind == "wall":
            normal = np.asarray(spec["normal"], dtype=np.float64)
            if normal.shape != (3,) or not np.isclose(np.linalg.norm(normal), 1.0):
                raise ValueError(f"{where}: wall needs a unit normal [nx, ny, nz], got {spec}")
            out.append(SimBarrier(name, "wall", frame, normal=normal, offset=float(spec["offset"])))
        else:
            out.append(SimBarrier(name, str(kind), frame, task_h=_plugin_h(where, spec)))
    return out


def _plugin_h(where: str, spec: dict[str, Any]) -> Callable[[np.ndarray], float]:
    """h at a world position by the registered barrier plugin ``spec["type"]`` (its ``h_task``)."""
    import torch

    from barrierflow.registry import build_plugin

    barrier = build_plugin({k: v for k, v in spec.items() if k != "name"}, where)
    if not callable(getattr(barrier, "h_task", None)):
        raise ValueError(f"{where}.type={spec.get('type')!r}: not a barrier on frame positions (it has no h_task)")

    def h(p: np.ndarray) -> float:
        value, _ = barrier.h_task(torch.as_tensor(p, dtype=torch.float64).view(1, 1, -1))
        return float(value.reshape(()))

    return h


def measure(
    barriers: list[SimBarrier], model: mujoco.MjModel, data: mujoco.MjData
) -> dict[str, float]:
    """h for every barrier at the current simulator state (after ``mj_step``/``mj_forward``)."""
    return {b.name: b.h(data.site(b.frame).xpos) for b in barriers}
