"""The recipes' own filter on their real arms: SO-101 and QArm kinematics, barriers and terms, batch 1.

Chunks are expert-like straight joint-space motions from a state near the zone: ``risky`` ones end
inside it (the filter must act), ``calm`` ones end elsewhere outside (most closed-loop chunks).
The flow is the concentrated v = (x₁ − z)/(1 − τ), so the policy costs nothing and every
millisecond above the unfiltered run is the filter's. Unfiltered and filtered runs of one chunk are
timed back to back.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import torch

RECIPES = ("so101_pick_place", "qarm_table_cleanup")


def _waypoint_h(cb: Any, q: torch.Tensor, kin: Any) -> torch.Tensor:
    """Min over barriers of the exact barrier value at single configurations q (N, n)."""
    return cb.waypoint_h(q[:, None], kin)[:, 0].amin(-1)


def make_chunks(recipe_name: str, count: int, seed: int = 0,
                overrides: list[str] | None = None) -> tuple[Any, Any, list[dict[str, torch.Tensor]]]:
    """The recipe's CBF-FM (with ``key=value`` ``overrides``), its kinematics and ``count`` risky plus ``count``
    calm (state, target chunk) pairs."""
    from barrierflow.config import load_recipe
    from barrierflow.sim.robots import get_robot

    recipe = load_recipe(recipe_name, overrides)
    robot = get_robot(recipe.env.robot)
    kin = robot.kinematics()
    cb = recipe.safety.build(kin)
    horizon = recipe.policy.chunk_size
    span = 90.0 if robot.units == "deg" else 1.5
    gen = torch.Generator().manual_seed(seed)
    cand = (torch.rand(20000, kin.dof, generator=gen, dtype=torch.float64) - 0.5) * 2 * span
    h = _waypoint_h(cb, cand, kin)
    if not (h < 0).any():
        raise ValueError(f"recipe {recipe_name!r}: no sampled configuration is inside its barriers")
    inside = cand[h < 0.5 * h.min()]
    positive = h[h > 0]
    border = cand[(h > 0) & (h < positive.quantile(0.03))]  # safe states close to the zone
    outside = cand[h > positive.quantile(0.03)]
    chunks = []
    s = torch.linspace(0, 1, horizon, dtype=torch.float64)[:, None]
    for kind, pool in (("risky", inside), ("calm", outside)):
        for i in range(count):
            start = border[(i * 7919) % len(border)]
            ends = pool[(pool - start).norm(dim=-1).argsort()[:50]]
            end = ends[torch.randint(len(ends), (1,), generator=gen)][0]
            end = start + (end - start).clamp(-0.25 * span, 0.25 * span)  # a chunk's reach: a fraction of the range
            target = start + s * (end - start)
            noise = torch.randn(1, horizon, kin.dof, generator=gen, dtype=torch.float64)
            chunks.append({"kind": kind, "state": start[None], "target": target,
                           "z0": start + noise * 0.05 * span})
    return cb, kin, chunks


def run_recipe(recipe_name: str, count: int, steps: int, device: str,
               overrides: list[str] | None = None) -> list[dict[str, Any]]:
    """Rows (one per chunk kind) of added ms per chunk (p50, p99), breakdown, cuts and safety; ``overrides``
    (``key=value``, as ``--set``) change the recipe first, e.g. its ``safety.terms``."""
    from barrierflow.flow import Sampler

    cb, kin, chunks = make_chunks(recipe_name, count, overrides=overrides)
    dev = torch.device(device)
    per_kind: dict[str, dict[str, list[float]]] = {}
    for i, c in enumerate(chunks):
        target = c["target"].to(dev)

        def flow(z, tau, cond, target=target):
            return (target - z) / (1 - tau.view(-1, 1, 1)).clamp_min(1e-3)

        z0, state = c["z0"].to(dev), c["state"].to(dev)
        if i == 0:  # warm-up: caches, first-call costs
            Sampler(flow, steps, callbacks=[cb]).sample(z0=z0.clone(), robot_state=state)
        t0 = time.perf_counter()
        Sampler(flow, steps).sample(z0=z0.clone(), robot_state=state)
        t1 = time.perf_counter()
        z, trace = Sampler(flow, steps, callbacks=[cb]).sample(z0=z0.clone(), robot_state=state)
        t2 = time.perf_counter()
        stat = per_kind.setdefault(c["kind"], {k: [] for k in ("none", "cbf", "kin", "qp", "qp_step", "cbf_total",
                                                                "cuts", "safe", "unmet", "certified")})
        stat["none"].append((t1 - t0) * 1e3)
        stat["cbf"].append((t2 - t1) * 1e3)
        active = [r for r in trace.steps if "cbf_ms" in r]
        stat["kin"].append(sum(r["kin_ms"] for r in active))
        stat["qp"].append(sum(r["solve_ms"] for r in active))
        stat["qp_step"].extend(r["solve_ms"] for r in active)
        stat["cbf_total"].append(sum(r["cbf_ms"] for r in active))
        stat["cuts"].extend(int(r.get("cbf_cuts", 0)) for r in active)
        stat["safe"].append(float(cb.waypoint_h(z.cpu().double(), kin).amin() >= 0))
        stat["unmet"].append(float(trace.summary["cbf_unmet_steps"].sum()))
        stat["certified"].append(float(trace.summary["cbf_certified"].all()))
    rows = []
    for kind, st in per_kind.items():
        added = sorted(b - a for a, b in zip(st["none"], st["cbf"], strict=True))
        base = statistics.median(st["none"])
        cuts = st["cuts"]
        rows.append({
            "recipe": recipe_name, "chunks": kind, "n": len(added), "device": device,
            "unfiltered_ms_p50": round(base, 3),
            "added_ms_p50": round(_quantile(added, 0.5), 3), "added_ms_p99": round(_quantile(added, 0.99), 3),
            "ratio_p50": round(statistics.median(st["cbf"]) / base, 3),
            "breakdown_ms_mean": {
                "kinematics": round(statistics.mean(st["kin"]), 3),
                "qp": round(statistics.mean(st["qp"]), 3),
                "python_and_tensor_overhead": round(statistics.mean(st["cbf_total"]) - statistics.mean(st["kin"])
                                                    - statistics.mean(st["qp"]), 3),
                "outside_on_velocity": round(statistics.mean(st["cbf"]) - statistics.mean(st["cbf_total"]) - base, 3),
            },
            "qp_ms_per_active_step": round(statistics.mean(st["qp_step"]), 4) if st["qp_step"] else None,
            "cuts_per_active_step": {str(k): cuts.count(k) for k in sorted(set(cuts))},
            "unmet_steps": sum(st["unmet"]),
            "safe_fraction": round(statistics.mean(st["safe"]), 3),
            "certified_fraction": round(statistics.mean(st["certified"]), 3),
        })
    return rows


def _quantile(sorted_values: list[float], q: float) -> float:
    """Linear-interpolation quantile of an ascending list."""
    pos = q * (len(sorted_values) - 1)
    lo = int(pos)
    hi = min(lo + 1, len(sorted_values) - 1)
    return sorted_values[lo] + (sorted_values[hi] - sorted_values[lo]) * (pos - lo)
