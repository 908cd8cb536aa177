"""What a sampling run leaves behind: per-step records and per-sample summaries."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import torch


@dataclass
class SampleTrace:
    """Per-step records (``steps[k][key]``, tensors of shape ``(B,)`` or floats) and
    per-sample summaries (``summary[key]``: the safety certificate, counters…).

    The sampler records ``tau`` and ``delta_norm`` at every step; safety callbacks add
    ``h`` (the chunk barrier), ``active``, ``qp_status``, ``solve_ms`` and more.
    """

    steps: list[dict[str, Any]] = field(default_factory=list)
    summary: dict[str, Any] = field(default_factory=dict)

    def log(self, key: str, value: Any) -> None:
        """Record ``value`` under ``key`` for the current step."""
        if not self.steps:
            raise RuntimeError("SampleTrace.log called before the first step began")
        self.steps[-1][key] = value.detach() if isinstance(value, torch.Tensor) and value.requires_grad else value

    def begin_step(self, step: int, tau: float) -> None:
        self.steps.append({"step": step, "tau": tau})

    def keys(self) -> list[str]:
        """All per-step keys recorded at least once."""
        seen: dict[str, None] = {}
        for record in self.steps:
            seen.update(dict.fromkeys(record))
        return list(seen)

    def stack(self, key: str, fill: float = float("nan")) -> torch.Tensor:
        """``(steps, …)`` tensor of ``key``; steps that did not record it are ``fill``."""
        values = [r.get(key) for r in self.steps]
        template = next((v for v in values if v is not None), None)
        if template is None:
            raise KeyError(f"key {key!r} was never recorded; recorded keys: {self.keys()}")
        template = torch.as_tensor(template, dtype=torch.float64)
        rows = [
            torch.full_like(template, fill) if v is None else torch.as_tensor(v, dtype=torch.float64)
            for v in values
        ]
        return torch.stack(rows)

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible form (tensors become lists) for logs and result files."""
        def plain(v: Any) -> Any:
            if isinstance(v, torch.Tensor):
                return v.tolist()
            if isinstance(v, dict):
                return {k: plain(x) for k, x in v.items()}
            if isinstance(v, list | tuple):
                return [plain(x) for x in v]
            return v

        return {"steps": [plain(r) for r in self.steps], "summary": plain(self.summary)}
