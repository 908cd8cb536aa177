"""``barrierflow demo``: a point robot whose unfiltered flow samples cross obstacles, made safe by CBF-FM."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import torch

H, STEPS, TAU_S = 24, 10, 0.5
MIN_STEPS = 2  # CBF-FM corrects the Euler steps from τ = TAU_S on: with one step (τ = 0 only) it never acts
SMOOTHING = 100.0  # λ of the correction smoothing λ‖D(y − y0)‖² (robot dt = 1/30 s): detours, not dents
SPHERE_C, SPHERE_R, WALL_Y = (0.0, 2.0), 0.5, 2.6


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``demo`` sub-command."""
    p = sub.add_parser("demo", help="safe sampling demo: unfiltered vs CBF-FM on a 2-D point robot")
    p.add_argument("--out", default="outputs/demo/", help="output folder of the plot")
    p.add_argument("--batch", type=int, default=32, help="chunks sampled (>= 1)")
    p.add_argument("--steps", type=int, default=STEPS, help=f"Euler steps (>= {MIN_STEPS}; π0 uses 10)")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    p.set_defaults(func=main)


def targets(batch: int, gen: torch.Generator) -> torch.Tensor:
    """Concentrated targets (B, H, 2): lines from (−2, 1) to (2, 3) with small random shifts."""
    from barrierflow.flow.synthetic import line_chunk

    base = line_chunk((-2.0, 1.0), (2.0, 3.0), H)
    shift = 0.15 * torch.randn(batch, 1, 2, generator=gen, dtype=torch.float64)
    bend = 0.3 * torch.randn(batch, 1, 1, generator=gen, dtype=torch.float64)
    s = torch.linspace(0, 1, H, dtype=torch.float64).view(1, -1, 1)
    return base + shift + bend * torch.sin(torch.pi * s) * torch.tensor([0.0, 1.0], dtype=torch.float64)


def simulate(batch: int, steps: int, seed: int) -> dict[str, Any]:
    """Sample unfiltered and CBF-FM chunks from the same noise; returns chunks and metrics."""
    from barrierflow.flow import Sampler
    from barrierflow.flow.synthetic import concentrated_velocity
    from barrierflow.kinematics import PointKinematics
    from barrierflow.registry import load_plugin

    CBFFM, Smoothing = load_plugin("cbf_fm"), load_plugin("smoothing")
    SphereBarrier, WallBarrier = load_plugin("sphere"), load_plugin("wall")

    gen = torch.Generator().manual_seed(seed)
    kin = PointKinematics(2)
    barriers = [SphereBarrier(list(SPHERE_C), SPHERE_R), WallBarrier([0.0, -1.0], -WALL_Y)]
    x1 = targets(batch, gen)
    z0 = torch.randn(batch, H, 2, generator=gen, dtype=torch.float64)
    cb = CBFFM(barriers, kin, alpha=min(5.0, 0.9 * steps), kappa=200.0, tau_s=TAU_S,
               condition="discrete", recovery="finite_time", terms=[Smoothing(SMOOTHING, 1.0 / 30.0)])
    out: dict[str, Any] = {}
    for name, callbacks in (("unfiltered", []), ("cbf_fm", [cb])):
        sampler = Sampler(concentrated_velocity, steps, callbacks=callbacks, chunk_shape=(H, 2))
        sampler.sample(z0=z0[:1], condition=x1[:1])  # warm-up
        t0 = time.perf_counter()
        chunk, _ = sampler.sample(z0=z0, condition=x1)
        ms = (time.perf_counter() - t0) * 1e3 / batch
        h = torch.stack([b.evaluate(chunk, kin)[0] for b in barriers]).amin(0).amin(1)  # (B,)
        out[name] = {"chunk": chunk, "min_h": h, "ms": ms}
    out["cbf_fm"]["mean_shift"] = float((out["cbf_fm"]["chunk"] - out["unfiltered"]["chunk"]).norm(dim=-1).mean())
    out["unfiltered"]["mean_shift"] = 0.0
    return out


def plot_bounds(result: dict[str, Any], margin: float = 0.08) -> tuple[tuple[float, float], tuple[float, float]]:
    """x and y limits holding every drawn chunk of both panels, the sphere and the wall's edge, plus ``margin``
    of each span on every side."""
    points = torch.cat([result[name]["chunk"].reshape(-1, 2) for name in ("unfiltered", "cbf_fm")])
    lo, hi = points.amin(0).tolist(), points.amax(0).tolist()
    lo = [min(lo[0], SPHERE_C[0] - SPHERE_R), min(lo[1], SPHERE_C[1] - SPHERE_R)]
    hi = [max(hi[0], SPHERE_C[0] + SPHERE_R), max(hi[1], SPHERE_C[1] + SPHERE_R, WALL_Y)]
    pad = [margin * (h - low) for low, h in zip(lo, hi, strict=True)]
    return (lo[0] - pad[0], hi[0] + pad[0]), (lo[1] - pad[1], hi[1] + pad[1])


def plot(result: dict[str, Any], path: Path, steps: int) -> None:
    """Save the two panels (unfiltered, CBF-FM) with the obstacles to ``path``: chunks coloured by whether they
    enter an obstacle, a dot at each chunk's last waypoint, the axes fitted to everything drawn."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle, Patch, Rectangle

    xlim, ylim = plot_bounds(result)
    obstacle = {"facecolor": "#d0d0d0", "edgecolor": "#707070", "hatch": "///", "lw": 0.8}
    colors = {True: "#1f5fbf", False: "#d62728"}  # safe chunk (min h >= 0), chunk entering an obstacle
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), sharex=True, sharey=True, layout="constrained")
    titles = {"unfiltered": "unfiltered flow", "cbf_fm": f"CBF-FM (discrete, {steps} steps)"}
    for ax, name in zip(axes, ("unfiltered", "cbf_fm"), strict=True):
        ax.add_patch(Rectangle((xlim[0], WALL_Y), xlim[1] - xlim[0], ylim[1] - WALL_Y, **obstacle))
        ax.add_patch(Circle(SPHERE_C, SPHERE_R, **obstacle))
        chunks, min_h = result[name]["chunk"].numpy(), result[name]["min_h"].numpy()
        for c, h in zip(chunks, min_h, strict=True):
            color = colors[bool(h >= 0)]
            ax.plot(c[:, 0], c[:, 1], "-", color=color, alpha=0.6, lw=1.2)
            ax.plot(c[-1, 0], c[-1, 1], "o", color=color, alpha=0.8, ms=3.5)
        safe = float((result[name]["min_h"] >= 0).double().mean())
        ax.set_title(f"{titles[name]} — {100 * safe:.0f}% safe")
        ax.set_aspect("equal")
        ax.set_xlim(*xlim)
        ax.set_ylim(*ylim)
        ax.grid(alpha=0.25)
        ax.set_xlabel("x")
    axes[0].set_ylabel("y")
    handles = [
        Patch(**obstacle, label=f"obstacle (sphere, wall y > {WALL_Y})"),
        Line2D([], [], color=colors[True], label="safe chunk (min h ≥ 0)"),
        Line2D([], [], color=colors[False], label="chunk entering an obstacle (min h < 0)"),
        Line2D([], [], ls="", marker="o", ms=4, color="black", label="chunk end (last waypoint)"),
    ]
    fig.legend(handles=handles, loc="outside lower center", ncols=4, fontsize=9, frameon=False)
    fig.suptitle("barrierflow: Control Barrier Functions inside the flow-matching denoising loop\n"
                 f"{len(chunks)} chunks of {H} waypoints, sampled from the same noise in both panels", fontsize=11)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    plt.close(fig)


def format_table(result: dict[str, Any]) -> str:
    """Small text table: safe fraction, min h, mean shift from the unfiltered chunk, ms/sample; a line says
    what the shift is."""
    lines = [f"{'sampler':<12}{'safe':>8}{'min h':>10}{'mean shift':>12}{'ms/sample':>11}"]
    for name in ("unfiltered", "cbf_fm"):
        r = result[name]
        safe = float((r["min_h"] >= 0).double().mean())
        lines.append(f"{name:<12}{100 * safe:>7.1f}%{float(r['min_h'].min()):>10.3f}{r['mean_shift']:>12.4f}"
                     f"{r['ms']:>11.3f}")
    lines.append("mean shift: mean distance (plot units) of a waypoint from the same waypoint of the unfiltered "
                 "chunk sampled from the same noise")
    return "\n".join(lines)


def check_options(args: argparse.Namespace) -> Path:
    """Refuse bad options before sampling, naming the option; returns the output folder, created."""
    if args.batch < 1:
        raise ValueError(f"--batch={args.batch}: expected >= 1 (chunks sampled)")
    if args.steps < MIN_STEPS:
        raise ValueError(
            f"--steps={args.steps}: expected >= {MIN_STEPS}: CBF-FM corrects only the Euler steps that start at "
            f"τ >= τ_s = {TAU_S}, and with fewer than {MIN_STEPS} steps no step does"
        )
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: a file, expected a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"--out {out}: cannot create the folder ({err.strerror})") from None
    return out


def main(args: argparse.Namespace) -> int:
    """Run the demo, print the table and the plot's path."""
    out = check_options(args)
    torch.set_num_threads(1)
    result = simulate(args.batch, args.steps, args.seed)
    print(f"point robot, {args.batch} chunks of {H} waypoints, sphere c={SPHERE_C} r={SPHERE_R} + wall y <= {WALL_Y}")
    print(format_table(result))
    path = out / "safe_sampling.png"
    plot(result, path, args.steps)
    print(f"plot: {path}")
    return 0
