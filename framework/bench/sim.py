"""``barrierflow bench sim``: physics steps/s, rendered frames/s and expert episodes/s per
scene at the recipe's resolution, plus the expert's success and barrier-violation rates."""

from __future__ import annotations

import argparse
import time
from typing import Any

RECIPES = ("so101_pick_place", "qarm_table_cleanup")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``bench sim``."""
    parser.add_argument("--episodes", type=int, default=50, help="expert episodes (seeds 0..N-1)")
    parser.add_argument("--recipes", nargs="+", default=list(RECIPES), help="recipes to measure")
    parser.add_argument(
        "--image-episodes",
        type=int,
        default=3,
        help="expert episodes with camera rendering, for episodes/s with images",
    )


def _expert_run(env: Any, expert: Any, seeds: range) -> dict[str, Any]:
    from barrierflow.sim.collect import run_episode

    succ, viol, steps = 0, 0, 0
    by_scenario: dict[str, list[int]] = {}
    t0 = time.perf_counter()
    for seed in seeds:
        _, summary = run_episode(env, expert, seed, keep_frames=False)  # the loop collection runs
        steps += summary["frames"]
        succ += summary["success"]
        viol += summary["h_min"] < 0
        sc = by_scenario.setdefault(summary["scenario"] or "all", [0, 0, 0])
        sc[0] += 1
        sc[1] += summary["success"]
        sc[2] += summary["h_min"] < 0
    dt = time.perf_counter() - t0
    n = max(len(seeds), 1)
    return {
        "episodes": len(seeds),
        "success_rate": succ / n,
        "violation_rate": viol / n,
        "episodes_per_s": len(seeds) / dt,
        "control_steps_per_s": steps / dt,
        "mean_episode_steps": steps / n,
        "by_scenario": {
            k: {"episodes": v[0], "success_rate": v[1] / v[0], "violation_rate": v[2] / v[0]}
            for k, v in by_scenario.items()
        },
    }


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Measure every recipe's scene; returns one dict per recipe."""
    from barrierflow.sim.gl import default_backend

    default_backend()  # before mujoco is first imported
    import mujoco

    from barrierflow.config import load_recipe
    from barrierflow.sim import ENV_IDS
    from barrierflow.sim.collect import make_env
    from barrierflow.sim.experts import make_expert
    from barrierflow.sim.gl import check_renderer

    recipes = [load_recipe(name) for name in args.recipes]
    for recipe in recipes:  # before any measurement: every name fails or none
        if recipe.env.task not in ENV_IDS:
            raise ValueError(
                f"--recipes {recipe.name}: env.task={recipe.env.task!r} is not an arm scene; bench sim measures "
                f"{sorted(ENV_IDS)} (Maze2D's PointMaze is gymnasium_robotics'; eval reports its plan times)"
            )
    if args.episodes < 1 or args.image_episodes < 1:
        raise ValueError(f"--episodes={args.episodes}, --image-episodes={args.image_episodes}: expected at least 1")
    out: dict[str, Any] = {}
    for recipe in recipes:
        name = recipe.name
        env = make_env(recipe, cameras=())
        base = env.unwrapped
        env.reset(seed=0)
        n = 2000
        t0 = time.perf_counter()
        mujoco.mj_step(base.model, base.data, nstep=n)
        physics = n / (time.perf_counter() - t0)
        expert = make_expert(env)
        state_only = _expert_run(env, expert, range(args.episodes))
        env.close()

        # a state-only recipe (env.cameras: []) renders nothing itself: time the scene's own cameras
        cameras = tuple(recipe.env.cameras) or tuple(base.model.camera(i).name for i in range(base.model.ncam))
        img_env = make_env(recipe, cameras=cameras)
        ib = img_env.unwrapped
        check_renderer(ib.model)
        img_env.reset(seed=0)
        ib.render_camera(ib.cameras[0])  # warm-up (context creation)
        frames = 0
        t0 = time.perf_counter()
        for _ in range(100):
            for cam in ib.cameras:
                ib.render_camera(cam)
                frames += 1
        render = frames / (time.perf_counter() - t0)
        with_images = _expert_run(img_env, make_expert(img_env), range(args.image_episodes))
        img_env.close()
        out[name] = {
            "image_size": list(recipe.env.image_size),
            "cameras": list(cameras),
            "recipe_cameras": list(recipe.env.cameras),
            "timestep_s": float(base.model.opt.timestep),
            "physics_steps_per_s": physics,
            "render_frames_per_s": render,
            "expert": state_only,
            "expert_with_images_episodes_per_s": with_images["episodes_per_s"],
        }
    return out


def format_table(result: dict[str, Any]) -> str:
    """A plain-text table of :func:`run`'s result."""
    head = (
        f"{'scene':<20} {'phys st/s':>10} {'render fps':>10} {'success':>8} "
        f"{'violates':>8} {'ep/s':>6} {'ep/s img':>8}"
    )
    lines = [head, "-" * len(head)]
    for name, r in result.items():
        e = r["expert"]
        lines.append(
            f"{name:<20} {r['physics_steps_per_s']:>10.0f} {r['render_frames_per_s']:>10.0f} "
            f"{e['success_rate']:>8.0%} {e['violation_rate']:>8.0%} {e['episodes_per_s']:>6.2f} "
            f"{r['expert_with_images_episodes_per_s']:>8.2f}"
        )
    return "\n".join(lines)
