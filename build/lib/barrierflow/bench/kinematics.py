"""``barrierflow bench kinematics``: ms per FK + Jacobian call, pytorch-kinematics vs the analytic chain.

The recipes' robots (SO-101 in degrees, QArm in radians, gripper dimension included) at the
shapes the CBF-FM filter evaluates, ``(B, H, n)`` random configurations within the joint ranges.
Both implementations are timed side by side with interleaved repeats (after a warm-up), median
over repeats; ``speedup`` is pytorch-kinematics' time over the analytic one.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from collections.abc import Callable
from typing import Any

import torch

ROBOTS = ("so101", "qarm")
SHAPES = ("1x10", "64x50")
CALLS = ("position_and_jacobian", "position")
IMPLS = ("pytorch_kinematics", "analytic")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``bench kinematics``."""
    parser.add_argument("--robots", nargs="+", default=list(ROBOTS), choices=ROBOTS, help="robots")
    parser.add_argument("--shapes", nargs="+", default=list(SHAPES), help="batch x horizon, e.g. 1x10 64x50")
    parser.add_argument("--repeats", type=int, default=7, help="timed repeats per implementation (median reported)")
    parser.add_argument("--calls", type=int, default=50, help="calls per timed repeat")
    parser.add_argument("--dtype", default="float32", choices=("float32", "float64"), help="tensor dtype")
    parser.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch threads (1: no busy-wait contention on a shared 2-core CPU; 0: leave)")


def _shape(text: str) -> tuple[int, int]:
    try:
        batch, horizon = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--shapes: {text!r} is not BATCHxHORIZON (e.g. 1x10)") from None
    if batch < 1 or horizon < 1:
        raise ValueError(f"--shapes: {text!r}: batch and horizon must be >= 1")
    return batch, horizon


def _configurations(robot: Any, batch: int, horizon: int, dtype: torch.dtype, device: str) -> torch.Tensor:
    """``(B, H, n)`` random arm configurations within the joint ranges, in env units (gripper 0)."""
    import mujoco

    model = mujoco.MjModel.from_xml_path(str(robot.mjcf))
    lo = torch.tensor([model.joint(j).range[0] for j in robot.joints], dtype=torch.float64)
    hi = torch.tensor([model.joint(j).range[1] for j in robot.joints], dtype=torch.float64)
    u = torch.rand(batch, horizon, len(robot.joints), generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    arm = (lo + u * (hi - lo)) / robot.arm_scale()
    q = torch.cat([arm, torch.zeros(batch, horizon, 1, dtype=torch.float64)], dim=-1)
    return q.to(dtype=dtype, device=device)


def _time(fn: Callable[[], Any], calls: int, device: str) -> float:
    """Milliseconds per call of ``fn`` over ``calls`` back-to-back calls."""
    sync = torch.cuda.synchronize if device.startswith("cuda") else (lambda: None)
    sync()
    t0 = time.perf_counter()
    for _ in range(calls):
        fn()
    sync()
    return (time.perf_counter() - t0) * 1e3 / calls


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Time every (robot, shape, call, implementation); returns ``{"rows": [...], "config": ...}``."""
    from barrierflow.kinematics.reference import PytorchKinematicsChain
    from barrierflow.sim.robots import get_robot

    if args.repeats < 1 or args.calls < 1:
        raise ValueError(f"--repeats={args.repeats}, --calls={args.calls}: expected >= 1")
    shapes = [_shape(s) for s in args.shapes]
    if args.threads:
        torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    rows: list[dict[str, Any]] = []
    for name in args.robots:
        robot = get_robot(name)
        impls = {
            "pytorch_kinematics": PytorchKinematicsChain.from_mjcf(
                robot.mjcf, robot.tool_site, joints=[*robot.joints, None], units=robot.units,
                root_body=robot.base_body,
            ),
            "analytic": robot.kinematics(),
        }
        for batch, horizon in shapes:
            q = _configurations(robot, batch, horizon, dtype, args.device)
            ref_p, ref_j = impls["pytorch_kinematics"].position_and_jacobian(q)
            p, j = impls["analytic"].position_and_jacobian(q)
            diff = {"position": float((p - ref_p).abs().max()), "jacobian": float((j - ref_j).abs().max())}
            for call in CALLS:
                fns = {i: functools.partial(getattr(k, call), q) for i, k in impls.items()}
                for fn in fns.values():  # warm-up: caches, allocator
                    _time(fn, 5, args.device)
                times: dict[str, list[float]] = {i: [] for i in IMPLS}
                for r in range(args.repeats):
                    for i in IMPLS if r % 2 == 0 else IMPLS[::-1]:
                        times[i].append(_time(fns[i], args.calls, args.device))
                ms = {i: statistics.median(v) for i, v in times.items()}
                rows.append({
                    "robot": name, "batch": batch, "horizon": horizon, "call": call,
                    "pytorch_kinematics_ms": round(ms["pytorch_kinematics"], 4),
                    "analytic_ms": round(ms["analytic"], 4),
                    "speedup": round(ms["pytorch_kinematics"] / ms["analytic"], 2),
                    "max_abs_diff": diff["position"] if call == "position" else max(diff.values()),
                })
    return {
        "rows": rows,
        "config": {"dtype": args.dtype, "device": args.device, "threads": torch.get_num_threads(),
                   "repeats": args.repeats, "calls": args.calls,
                   "max_abs_diff": "largest |analytic − pytorch-kinematics| over the batch (m, or m per env unit)"},
    }


def format_table(result: dict[str, Any]) -> str:
    """README-ready markdown table of ``run``'s result."""
    lines = ["| robot | B × H | call | pytorch-kinematics ms | analytic ms | speedup |",
             "|---|---:|---|---:|---:|---:|"]
    for r in result["rows"]:
        lines.append(f"| {r['robot']} | {r['batch']} × {r['horizon']} | {r['call']} | "
                     f"{r['pytorch_kinematics_ms']:.3f} | {r['analytic_ms']:.3f} | {r['speedup']:.1f}× |")
    return "\n".join(lines)
