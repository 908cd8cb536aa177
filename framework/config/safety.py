"""The ``safety`` section of a recipe: which barriers and CBF-FM settings the sampler uses."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

from barrierflow.config.base import ConfigError

if TYPE_CHECKING:
    from barrierflow.kinematics import Kinematics


@dataclass
class SafetyConfig:
    """CBF-FM settings (Algorithm 1) and the barriers/terms as plugin specs ``{type: ..., ...}``.

    ``condition: discrete`` is the default because the recipes sample with 10 Euler steps,
    where the paper's continuous condition does not bound h after the large final jumps of a
    concentrated policy (see the README). ``dt`` is the robot's control period for E2E-CBF.
    ``inflate`` (metres) enlarges the built-in barriers for the filter only — spheres by a
    larger radius, walls by a shifted offset — so that a position controller's tracking error
    does not carry the executed arm across the true boundary the simulator measures.
    ``pinned``: waypoints the sampler inpaints (the maze planner's start and goal, ``[0, -1]``),
    held by CBF-FM's QP.
    """

    method: Literal["none", "cbf_fm", "e2e_cbf"] = "cbf_fm"
    alpha: float = 5.0
    kappa: float = 50.0
    tau_s: float = 0.5
    condition: Literal["continuous", "discrete"] = "discrete"
    recovery: Literal["none", "finite_time"] = "finite_time"
    margin: float = 0.0
    sqp_iters: int = 8
    waypoint_rows: int = 8
    pinned: list[int] = field(default_factory=list)
    dt: float = 1.0 / 30.0
    inflate: float = 0.0
    barriers: list[dict[str, Any]] = field(default_factory=list)
    terms: list[dict[str, Any]] = field(default_factory=list)

    def validate(self) -> None:
        if self.inflate < 0:
            raise ConfigError(f"safety.inflate: must be >= 0 (metres), got {self.inflate}")
        if isinstance(self.sqp_iters, bool) or not isinstance(self.sqp_iters, int) or self.sqp_iters < 1:
            raise ConfigError(
                f"safety.sqp_iters: expected an integer >= 1 (cuts per denoising step), got {self.sqp_iters!r}"
            )
        if isinstance(self.waypoint_rows, bool) or not isinstance(self.waypoint_rows, int) or self.waypoint_rows < 0:
            raise ConfigError(
                "safety.waypoint_rows: expected an integer >= 0 (a recovering chunk's worst waypoints given their own "
                f"cut rows), got {self.waypoint_rows!r}"
            )
        for key in ("alpha", "kappa", "dt"):
            if getattr(self, key) <= 0:
                raise ConfigError(f"safety.{key}: must be > 0, got {getattr(self, key)}")
        if not 0.0 <= self.tau_s <= 1.0:
            raise ConfigError(f"safety.tau_s: must lie in [0, 1], got {self.tau_s}")
        if self.method != "none" and not self.barriers:
            raise ConfigError(f"safety.barriers: method {self.method!r} needs at least one barrier")
        for section in ("barriers", "terms"):
            for i, spec in enumerate(getattr(self, section)):
                if "type" not in spec:
                    raise ConfigError(
                        f"safety.{section}[{i}]: plugin spec {spec!r} needs a 'type' (see `barrierflow plugins`)"
                    )

    def build_as(self, method: Literal["cbf_fm", "e2e_cbf"], kinematics: Kinematics, fps: int) -> Any:
        """This section's barriers and settings as the ``method`` plugin (E2E-CBF filters at the control
        period ``1 / fps``): one recipe, either filter (evaluation's modes, filtered collection)."""
        dt = 1.0 / fps if method == "e2e_cbf" else self.dt
        return dataclasses.replace(self, method=method, dt=dt).build(kinematics)

    def build(self, kinematics: Kinematics) -> Any:
        """The configured safety plugin (a CBFFM sampler callback or an E2ECBF filter), or None.

        Plugins are instantiated by registered name, so third-party barriers work here too.
        """
        from barrierflow.registry import build_plugin, load_plugin

        if self.method == "none":
            return None
        barriers = [build_plugin(self._inflated(spec), f"safety.barriers[{i}]") for i, spec in enumerate(self.barriers)]
        if self.method == "e2e_cbf":
            return load_plugin("e2e_cbf")(barriers, kinematics, alpha=self.alpha, dt=self.dt, kappa=self.kappa)
        return load_plugin("cbf_fm")(
            barriers,
            kinematics,
            alpha=self.alpha,
            kappa=self.kappa,
            tau_s=self.tau_s,
            terms=[build_plugin(spec, f"safety.terms[{i}]") for i, spec in enumerate(self.terms)],
            condition=self.condition,
            recovery=self.recovery,
            margin=self.margin,
            sqp_iters=self.sqp_iters,
            waypoint_rows=self.waypoint_rows,
            pinned=self.pinned,
        )

    def _inflated(self, spec: dict[str, Any]) -> dict[str, Any]:
        """A built-in barrier spec enlarged by ``inflate`` (other plugins are left as they are)."""
        if not self.inflate:
            return spec
        if spec["type"] == "sphere" and "radius" in spec:  # no radius: build_plugin names it missing
            return {**spec, "radius": spec["radius"] + self.inflate}
        if spec["type"] == "wall":  # h = ⟨n̂, p⟩ − d with a unit normal: move the plane by inflate
            return {**spec, "offset": spec.get("offset", 0.0) + self.inflate}
        return spec
