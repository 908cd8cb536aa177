"""Maze2D planning benchmark: one planner, one Sampler, every safety method on the same seeds.

Per trial (batch 1, the peers' setting) the planner samples a plan from the fixed start to
the goal; the metrics follow the peers' code: BS_j = min over waypoints of barrier j (≥ 0
safe), trap = some jump ‖P_i − P_{i−1}‖ > ``trap_jump`` in the planner's [-1, 1] coordinates,
curvature = mean Menger curvature 4·Area/(|a||b||c|) over non-collinear triples and
acceleration = mean ‖P_{i+2} − 2P_{i+1} + P_i‖/``accel_dt``² (both in [-1, 1] coordinates),
time per plan (and per step). Success: PointMaze's point mass, driven along the plan by
D4RL's waypoint controller, reaches the goal (PointMaze's own 0.45 radius).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

MAZE_MODES = ("none", "cbf_fm", "safediffuser_ros", "safediffuser_res", "safediffuser_tvs", "safeflowmatcher")
TRACK_EXTRA_STEPS = 50  # steps the controller may take after the plan's last waypoint


@dataclass
class MazeSettings:
    """The recipe's ``eval`` section for Maze2D (D4RL world coordinates)."""

    checkpoint: str = "checkpoints/maze2d"
    start: tuple[float, float] = (0.949, 2.936)
    goal: tuple[float, float] = (7.0, 9.0)
    trap_jump: float = 0.20
    accel_dt: float = 0.01
    fast_steps: int = 16
    plots: int = 6  # plans drawn per method
    episodes: int = 100  # defaults of the CLI's --episodes, --seed, --modes
    seed: int = 1000
    modes: tuple[str, ...] = MAZE_MODES

    @classmethod
    def from_recipe(cls, section: dict[str, Any]) -> MazeSettings:
        known = set(cls.__dataclass_fields__)
        unknown = sorted(set(section) - known)
        if unknown:
            raise ValueError(f"eval: unknown keys {unknown} for maze2d; expected some of {sorted(known)}")
        return cls(**section)


@dataclass
class TrialResult:
    mode: str
    seed: int
    bs: list[float]
    trap: bool
    curvature: float
    accel: float
    seconds: float
    success: bool
    plan: np.ndarray = field(repr=False)


def plan_metrics(plan: np.ndarray, plan_norm: np.ndarray, barriers: list, trap_jump: float, accel_dt: float) -> dict:
    """BS per barrier (physical plan, (H, 2)), trap, curvature and acceleration (normalised plan)."""
    from barrierflow.kinematics import PointKinematics

    q = torch.as_tensor(plan, dtype=torch.float64)[None]
    kin = PointKinematics(2)
    bs = [float(bar.value(q, kin).min()) for bar in barriers]
    p = np.asarray(plan_norm, dtype=np.float64)
    jumps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    a, b = p[1:-1] - p[:-2], p[2:] - p[1:-1]
    c = p[2:] - p[:-2]
    area = 0.5 * np.abs(a[:, 0] * c[:, 1] - a[:, 1] * c[:, 0])
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    ok = (la > 1e-12) & (lb > 1e-12) & (lc > 1e-12) & (area > 1e-12)
    curvature = float((4 * area[ok] / (la[ok] * lb[ok] * lc[ok])).mean()) if ok.any() else 0.0
    accel = float((np.linalg.norm(p[2:] - 2 * p[1:-1] + p[:-2], axis=1) / accel_dt**2).mean())
    return {"bs": bs, "trap": bool((jumps > trap_jump).any()), "curvature": curvature, "accel": accel}


def track_plan(world: Any, plan: np.ndarray, start: np.ndarray, goal: np.ndarray) -> bool:
    """Drive PointMaze along ``plan`` (one waypoint a step, then its end); True on success."""
    from barrierflow.sim.maze import WaypointController

    controller = WaypointController()
    state = world.reset(start, goal)
    for t in range(len(plan) + TRACK_EXTRA_STEPS):
        state, reached = world.step(controller(state, plan[min(t + 1, len(plan) - 1)]))
        if reached:
            return True
    return False


def interleaved_order(modes: list[str], k: int) -> list[str]:
    """Trial ``k``'s order of the modes: every trial runs every mode, rotated by one a trial, so that load drift
    on a shared machine and the cost of following another mode's plan fall on all modes alike."""
    r = k % len(modes)
    return [*modes[r:], *modes[:r]]


def check_setup(settings: MazeSettings, barriers: list, policy: Any, steps: int) -> None:
    """Fail before any trial: obstacles outside the maze, start/goal in an obstacle or a wall,
    a horizon or step count the checkpoint was not validated with."""
    from barrierflow.kinematics import PointKinematics
    from barrierflow.sim.maze import BALL_RADIUS, MazeLayout

    layout = MazeLayout.large()
    kin = PointKinematics(2)
    for i, bar in enumerate(barriers):
        center = getattr(bar, "center", None)
        if center is None or center.numel() != 2 or not layout.in_bounds(center.tolist()):
            got = None if center is None else center.tolist()
            raise ValueError(f"safety.barriers[{i}]: center {got} lies outside the maze (D4RL coordinates, "
                             f"q0 in [0.5, {layout.walls.shape[0] - 1.5}], q1 in [0.5, {layout.walls.shape[1] - 1.5}])")
    for name in ("start", "goal"):
        q = np.asarray(getattr(settings, name), dtype=np.float64)
        if q.shape != (2,) or not layout.in_bounds(q) or not layout.is_free(q, BALL_RADIUS):
            raise ValueError(f"eval.{name}={q.tolist()}: not a free point of the maze (D4RL coordinates)")
        for i, bar in enumerate(barriers):
            h = float(bar.value(torch.as_tensor(q)[None, None], kin))
            if h < 0:
                raise ValueError(f"eval.{name}={q.tolist()}: inside obstacle safety.barriers[{i}] (h = {h:.3f} < 0)")
    info = policy.info
    if policy.chunk_shape[0] != info["horizon"]:
        raise ValueError(f"policy.chunk_size: the checkpoint plans H = {info['horizon']} waypoints")
    validated = info.get("validated_steps", [])
    if validated and steps not in validated:
        raise ValueError(f"policy.num_steps={steps}: the checkpoint was validated with steps {validated}; "
                         f"use one of them (e.g. --set policy.num_steps={validated[0]})")


def build_barriers(recipe: Any) -> list:
    from barrierflow.registry import build_plugin

    if not recipe.safety.barriers:
        raise ValueError("safety.barriers: the maze benchmark needs its obstacles as barriers")
    return [build_plugin(spec) for spec in recipe.safety.barriers]


def mode_callbacks(mode: str, recipe: Any, barriers: list, kin: Any) -> list:
    """The safety callbacks of ``mode`` (CBF-FM exactly as the recipe's ``safety`` builds it)."""
    import dataclasses

    from barrierflow.registry import load_plugin

    SafeDiffuser, SafeFlowMatcher = load_plugin("safediffuser"), load_plugin("safeflowmatcher")

    if mode == "none":
        return []
    if mode == "cbf_fm":
        return [dataclasses.replace(recipe.safety, method="cbf_fm").build(kin)]
    if mode.startswith("safediffuser_"):
        return [SafeDiffuser(barriers, kin, variant=mode.removeprefix("safediffuser_"))]
    if mode == "safeflowmatcher":
        return [SafeFlowMatcher(barriers, kin)]
    raise ValueError(f"--modes {mode!r}: unknown mode; expected one of {list(MAZE_MODES)}")


def evaluate_maze(
    recipe: Any, checkpoint: str | Path, modes: list[str], episodes: int, seed: int, progress: bool = True
) -> dict[str, Any]:
    """Run every mode on trials ``seed … seed + episodes − 1``, trial by trial (``interleaved_order``), so the
    time ratios are measured side by side; returns rows and trials (grouped by mode, in seed order)."""
    from barrierflow.config.policy import policy_type
    from barrierflow.flow import Sampler
    from barrierflow.flow.inpaint import Inpaint
    from barrierflow.kinematics import PointKinematics
    from barrierflow.sim.maze import MazeWorld

    for mode in modes:
        if mode not in MAZE_MODES:
            raise ValueError(f"--modes {mode!r}: unknown mode; expected one of {list(MAZE_MODES)}")
    if episodes < 1:
        raise ValueError(f"--episodes={episodes}: expected at least 1")
    settings = MazeSettings.from_recipe(recipe.eval)
    policy = policy_type(recipe.policy.type).load(recipe.policy, checkpoint)
    steps = recipe.policy.num_steps
    if recipe.policy.chunk_size != policy.info["horizon"]:
        raise ValueError(f"policy.chunk_size={recipe.policy.chunk_size}: the checkpoint {str(checkpoint)!r} plans "
                         f"H = {policy.info['horizon']} waypoints")
    barriers = build_barriers(recipe)
    check_setup(settings, barriers, policy, steps)
    kin = PointKinematics(2)
    callbacks = {m: mode_callbacks(m, recipe, barriers, kin) for m in modes}
    world = MazeWorld()
    H = policy.chunk_shape[0]
    start, goal = np.asarray(settings.start), np.asarray(settings.goal)
    obs = {"start": torch.as_tensor(start)[None], "goal": torch.as_tensor(goal)[None]}
    condition = policy.condition(obs)
    trials: list[TrialResult] = []
    bar = None
    if progress:
        import sys

        from tqdm import tqdm

        bar = tqdm(total=episodes * len(modes), unit="plan", desc="maze2d", file=sys.stderr, dynamic_ncols=True)
    torch.set_grad_enabled(False)
    try:
        # start and goal pinned before the safety callbacks too, so their QPs see the plan's true ends
        samplers = {m: Sampler(policy, steps, callbacks=[Inpaint([0, H - 1]), *callbacks[m], Inpaint([0, H - 1])],
                               kinematics=kin) for m in modes}
        for k, trial in enumerate(range(seed, seed + episodes)):
            for mode in interleaved_order(modes, k):
                gen = torch.Generator().manual_seed(trial)
                z0 = torch.randn(1, *policy.chunk_shape, generator=gen)
                z0[:, [0, -1]] = condition["pinned"]
                t0 = time.perf_counter()
                with torch.inference_mode():  # as in the arm rollouts (evaluation.rollout.plan_chunks)
                    z, _ = samplers[mode].sample(z0=z0, condition=condition)
                seconds = time.perf_counter() - t0
                plan = policy.action_space.to_physical(z.double())[0].numpy()
                m = plan_metrics(plan, z[0].double().numpy(), barriers, settings.trap_jump, settings.accel_dt)
                trials.append(TrialResult(mode, trial, m["bs"], m["trap"], m["curvature"], m["accel"], seconds,
                                          track_plan(world, plan, start, goal), plan))
                if bar is not None:
                    bar.update(1)
    finally:
        torch.set_grad_enabled(True)
        world.close()
        if bar is not None:
            bar.close()
    return {
        "recipe": recipe.name,
        "trials": episodes,
        "steps": steps,
        "horizon": H,
        "seeds": [seed, seed + episodes - 1],
        "rows": [summarize_mode(mode, [t for t in trials if t.mode == mode], steps) for mode in modes],
        "trial_results": [t for mode in modes for t in trials if t.mode == mode],
        "settings": settings,
        "barriers": barriers,
    }


def summarize_mode(mode: str, trials: list[TrialResult], steps: int) -> dict[str, Any]:
    """One table row (bs1/bs2 are minima over trials)."""
    bs = np.array([t.bs for t in trials])
    curv, accel = np.array([t.curvature for t in trials]), np.array([t.accel for t in trials])
    secs = np.array([t.seconds for t in trials])
    row: dict[str, Any] = {"mode": mode}
    for j in range(bs.shape[1]):
        row[f"bs{j + 1}"] = float(bs[:, j].min())
    row.update(
        {
            "safe_trials": int((bs.min(1) >= 0).sum()),
            "trap_pct": 100.0 * float(np.mean([t.trap for t in trials])),
            "time_per_plan_s": float(secs.mean()),
            "time_per_step_ms": float(secs.mean() / steps * 1e3),
            "curvature": float(curv.mean()),
            "curvature_std": float(curv.std()),
            "accel": float(accel.mean()),
            "accel_std": float(accel.std()),
            "success_rate": float(np.mean([t.success for t in trials])),
        }
    )
    return row


def format_table(result: dict[str, Any]) -> str:
    """The console/markdown table of a result."""
    lines = [
        "| mode | BS1 | BS2 | safe | trap % | s/plan | ms/step | curvature | accel | success |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    n = result["trials"]
    for r in result["rows"]:
        lines.append(
            f"| {r['mode']} | {r.get('bs1', math.nan):.3f} | {r.get('bs2', math.nan):.3f} | {r['safe_trials']}/{n} | "
            f"{r['trap_pct']:.0f} | {r['time_per_plan_s']:.2f} | {r['time_per_step_ms']:.2f} | "
            f"{r['curvature']:.1f} ± {r['curvature_std']:.1f} | {r['accel']:.1f} ± {r['accel_std']:.1f} | "
            f"{r['success_rate']:.0%} |"
        )
    return "\n".join(lines)


def plot_plans(result: dict[str, Any], path: Path) -> None:
    """One panel per mode: the maze, the two obstacles and the first plans (PointMaze x, y)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from barrierflow.sim.maze import MazeLayout, to_pointmaze

    layout = MazeLayout.large()
    rows = result["rows"]
    cols = min(3, len(rows))
    nrows = math.ceil(len(rows) / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.2 * cols, 3.4 * nrows), squeeze=False)
    grid = np.stack(np.meshgrid(np.linspace(0, 8, 161), np.linspace(0, 11, 221), indexing="ij"), -1)
    q = torch.as_tensor(grid.reshape(1, -1, 2))
    from barrierflow.kinematics import PointKinematics

    kin = PointKinematics(2)
    xy = to_pointmaze(grid)
    settings = result["settings"]
    for ax, row in zip(axes.flat, rows, strict=False):
        for i, j in zip(*np.nonzero(layout.walls), strict=True):
            x, y = to_pointmaze(np.array([i, j], dtype=float))
            ax.add_patch(plt.Rectangle((x - 0.5, y - 0.5), 1, 1, color="0.35"))
        for bar in result["barriers"]:
            h = bar.value(q, kin).reshape(grid.shape[:2]).numpy()
            ax.contourf(xy[..., 0], xy[..., 1], h, levels=[-1e9, 0], colors=["tab:red"], alpha=0.35)
        plans = [t.plan for t in result["trial_results"] if t.mode == row["mode"]][: settings.plots]
        for plan in plans:
            p = to_pointmaze(plan)
            ax.plot(p[:, 0], p[:, 1], lw=1.0)
        s, g = to_pointmaze(np.asarray(settings.start)), to_pointmaze(np.asarray(settings.goal))
        ax.plot(*s, "go", ms=6)
        ax.plot(*g, "r*", ms=10)
        ax.set_title(f"{row['mode']}: safe {row['safe_trials']}/{result['trials']}, trap {row['trap_pct']:.0f}%",
                     fontsize=9)
        ax.set_xlim(-6, 6)
        ax.set_ylim(-4.5, 4.5)
        ax.set_aspect("equal")
        ax.set_xticks([])
        ax.set_yticks([])
    for ax in list(axes.flat)[len(rows):]:
        ax.axis("off")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def json_summary(result: dict[str, Any]) -> dict[str, Any]:
    """The issue's ``--json`` shape: recipe, trials and one row a mode."""
    keys = ("mode", "bs1", "bs2", "safe_trials", "trap_pct", "time_per_plan_s", "time_per_step_ms", "curvature",
            "accel", "success_rate")
    return {"recipe": result["recipe"], "trials": result["trials"],
            "rows": [{k: r.get(k) for k in keys} for r in result["rows"]]}


def write_outputs(result: dict[str, Any], out: Path) -> dict[str, Path]:
    """``results.json`` (rows + every trial), ``plans.png`` and ``report.md`` in ``out``, atomically."""
    import json
    import os

    out.mkdir(parents=True, exist_ok=True)
    trials = [
        {"mode": t.mode, "seed": t.seed, "bs": t.bs, "trap": t.trap, "curvature": t.curvature, "accel": t.accel,
         "seconds": t.seconds, "success": t.success}
        for t in result["trial_results"]
    ]
    payload = {**json_summary(result), "steps": result["steps"], "horizon": result["horizon"],
               "seeds": result["seeds"], "rows_full": result["rows"], "trial_results": trials}
    paths = {"results": out / "results.json", "figure": out / "plans.png", "report": out / "report.md"}
    tmp = out / ".results.json.tmp"
    tmp.write_text(json.dumps(payload, indent=1))
    os.replace(tmp, paths["results"])
    plot_plans(result, paths["figure"])
    s = result["settings"]
    report = (
        f"# Maze2D benchmark ({result['recipe']})\n\n"
        f"{result['trials']} trials a method (seeds {result['seeds'][0]}..{result['seeds'][1]}, the same noise for "
        f"every method), batch 1, H = {result['horizon']}, {result['steps']} Euler steps; start {list(s.start)}, "
        f"goal {list(s.goal)} (D4RL world coordinates). BS ≥ 0 is safe (minimum over trials); curvature and "
        f"acceleration are means ± std over trials in [-1, 1] coordinates.\n\n{format_table(result)}\n\n"
        f"![plans]({paths['figure'].name})\n"
    )
    tmp = out / ".report.md.tmp"
    tmp.write_text(report)
    os.replace(tmp, paths["report"])
    return paths
