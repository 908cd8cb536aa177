"""The ``safety`` section of a recipe: which barriers and CBF-FM settings the sampler uses."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal


@dataclass
class SafetyConfig:
    """CBF-FM settings (Algorithm 1) and the barriers, as plugin specs ``{type: ..., ...}``."""

    method: Literal["none", "cbf_fm", "e2e_cbf"] = "cbf_fm"
    alpha: float = 5.0
    kappa: float = 50.0
    tau_s: float = 0.5
    condition: Literal["continuous", "discrete"] = "discrete"
    barriers: list[dict[str, Any]] = field(default_factory=list)
    terms: list[dict[str, Any]] = field(default_factory=list)
