"""``barrierflow bench safety``: safe fraction, displacement and time of CBF-FM, continuous vs
discrete condition, at 5/10/20/50 Euler steps, on concentrated flows and a random-weight policy.

Both conditions use ``recovery="finite_time"`` and α = min(5, 0.9·steps) (so αΔτ < 1). A chunk is
safe when the exact per-waypoint h is ≥ 0 at every waypoint (``trace.summary["min_h_end"]``);
the displacement is ‖chunk − unfiltered chunk‖ per waypoint for the same noise, averaged.
``max_step_ratio`` is the largest waypoint-to-waypoint step of the CBF-FM chunks over the
unfiltered ones', ``second_diff_ratio`` the same for the mean second difference (a robot can track
chunks whose ratios stay near 1). ``--smoothing`` is λ of the correction smoothing (robot dt 1/30 s).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import torch

CONDITIONS = ("continuous", "discrete")
STEPS = (5, 10, 20, 50)
FLOWS = ("concentrated_sphere", "concentrated_wall", "random_policy")
H = 16


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``bench safety``."""
    parser.add_argument("--batch", type=int, default=64, help="chunks per configuration")
    parser.add_argument("--steps", type=int, nargs="+", default=list(STEPS), help="Euler step counts")
    parser.add_argument("--flows", nargs="+", default=list(FLOWS), choices=FLOWS, help="flows to test")
    parser.add_argument("--tau-s", type=float, default=0.5, help="CBF activation time τ_s")
    parser.add_argument("--kappa", type=float, default=200.0, help="LSE sharpness κ")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (0: leave as is)")
    parser.add_argument("--smoothing", type=float, default=100.0,
                        help="λ of the correction smoothing (0: the closed form eq_qp_sol, no terms)")


def make_flow(name: str, batch: int) -> tuple[Callable[..., torch.Tensor], Any, Any, str]:
    """``(velocity, condition, barrier, barrier description)`` of flow ``name``."""
    from barrierflow.bench._flows import TinyVelocityMLP
    from barrierflow.flow import Sampler
    from barrierflow.flow.synthetic import concentrated_velocity, line_chunk
    from barrierflow.registry import load_plugin

    SphereBarrier, WallBarrier = load_plugin("sphere"), load_plugin("wall")

    if name.startswith("concentrated"):
        x1 = line_chunk((-2.0, 1.0), (2.0, 3.0), H)
        if name == "concentrated_sphere":
            return concentrated_velocity, x1, SphereBarrier([0.0, 2.0], 0.5), "sphere c=(0,2) r=0.5"
        return concentrated_velocity, x1, WallBarrier([0.0, -1.0], -2.5), "wall y<=2.5"
    net = TinyVelocityMLP(2, width=64, seed=0)
    # place a sphere on the unfiltered samples' mean waypoint so they cross it
    chunk, _ = Sampler(net, 10, chunk_shape=(H, 2)).sample(
        batch_size=256, generator=torch.Generator().manual_seed(123), dtype=torch.float64)
    center = chunk.reshape(-1, 2).mean(0)
    radius = float(0.5 * chunk.reshape(-1, 2).std(0).mean())
    desc = f"sphere c=({center[0]:.2f},{center[1]:.2f}) r={radius:.2f}"
    return net, None, SphereBarrier(center, radius), desc


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Every (flow, condition, steps) row; issue 5 §4 schema plus ``flow`` and ``barrier`` keys."""
    from barrierflow.flow import Sampler
    from barrierflow.kinematics import PointKinematics
    from barrierflow.registry import load_plugin

    CBFFM, Smoothing = load_plugin("cbf_fm"), load_plugin("smoothing")

    if args.batch < 1:
        raise ValueError(f"--batch={args.batch}: expected >= 1")
    if args.threads:
        torch.set_num_threads(args.threads)
    kin = PointKinematics(2)
    rows: list[dict[str, Any]] = []
    for flow in args.flows:
        velocity, condition, barrier, desc = make_flow(flow, args.batch)
        for steps in args.steps:
            z0 = torch.randn(args.batch, H, 2, generator=torch.Generator().manual_seed(steps), dtype=torch.float64)
            free, _ = Sampler(velocity, steps, chunk_shape=(H, 2)).sample(z0=z0, condition=condition)
            free_h = barrier.evaluate(free, kin)[0].amin(1)
            for cond in CONDITIONS:
                alpha = min(5.0, 0.9 * steps)
                terms = [Smoothing(args.smoothing, 1.0 / 30.0)] if args.smoothing > 0 else []
                cb = CBFFM(barrier, kin, alpha=alpha, kappa=args.kappa, tau_s=args.tau_s,
                           condition=cond, recovery="finite_time", terms=terms)
                sampler = Sampler(velocity, steps, callbacks=[cb], chunk_shape=(H, 2))
                sampler.sample(z0=z0[:1], condition=condition)  # warm-up
                t0 = time.perf_counter()
                chunk, trace = sampler.sample(z0=z0, condition=condition)
                ms = (time.perf_counter() - t0) * 1e3 / args.batch
                min_h = trace.summary["min_h_end"]
                rows.append({
                    "flow": flow, "barrier": desc, "condition": cond, "steps": steps,
                    "safe_fraction": float((min_h >= 0).double().mean()),
                    "mean_displacement": float((chunk - free).norm(dim=-1).mean()),
                    "ms_per_sample": round(ms, 4),
                    "unfiltered_safe_fraction": float((free_h >= 0).double().mean()),
                    "alpha": alpha,
                    "max_step_ratio": _ratio(_max_step(chunk), _max_step(free)),
                    "second_diff_ratio": _ratio(_second_diff(chunk), _second_diff(free)),
                })
    return {"rows": rows, "config": {"batch": args.batch, "H": H, "tau_s": args.tau_s, "kappa": args.kappa,
                                     "recovery": "finite_time", "smoothing": args.smoothing}}


def _ratio(value: float, reference: float) -> float | None:
    """value / reference, or None where the unfiltered reference is 0 (a straight line has no curvature)."""
    return round(value / reference, 4) if reference > 1e-9 else None


def _max_step(chunks: torch.Tensor) -> float:
    """Largest waypoint-to-waypoint step over all chunks (B, H, n)."""
    return float((chunks[:, 1:] - chunks[:, :-1]).norm(dim=-1).max())


def _second_diff(chunks: torch.Tensor) -> float:
    """Mean norm of the second difference z_{i+1} − 2 z_i + z_{i−1}."""
    return float((chunks[:, 2:] - 2 * chunks[:, 1:-1] + chunks[:, :-2]).norm(dim=-1).mean())


def format_table(result: dict[str, Any]) -> str:
    """README-ready markdown table of ``run``'s result."""
    lines = ["| flow | condition | steps | safe (unfiltered) | mean displacement | max step × | 2nd diff × "
             "| ms/sample |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in result["rows"]:
        lines.append(f"| {r['flow']} | {r['condition']} | {r['steps']} | {r['safe_fraction']:.3f} "
                     f"({r['unfiltered_safe_fraction']:.3f}) | {r['mean_displacement']:.4f} | "
                     f"{_cell(r['max_step_ratio'])} | {_cell(r['second_diff_ratio'])} | {r['ms_per_sample']:.3f} |")
    return "\n".join(lines)


def _cell(ratio: float | None) -> str:
    return "–" if ratio is None else f"{ratio:.2f}"
