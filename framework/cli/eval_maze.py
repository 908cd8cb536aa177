"""``barrierflow eval recipes/maze2d.yaml --modes ... --episodes N``: the Maze2D planning table.

The target is the recipe (its ``eval.checkpoint``, shipped in ``checkpoints/maze2d``) or a
``barrierflow fit`` run directory of it. Writes ``results.json``, ``plans.png`` and
``report.md`` under ``<run>/eval`` (a run directory) or ``runs/<recipe>/eval`` (a recipe).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

MAZE_MODES = ("none", "cbf_fm", "safediffuser_ros", "safediffuser_res", "safediffuser_tvs", "safeflowmatcher")


def maze_target(target: str) -> tuple[object, Path | None, Path] | None:
    """(recipe, checkpoint, out dir) when ``target`` is the maze recipe or a run of it, else None
    (checkpoint None: the recipe's ``eval.checkpoint``, after ``--set`` overrides)."""
    from barrierflow.config import Recipe, from_dict, load_recipe
    from barrierflow.config.base import ConfigError

    path = Path(target)
    if (path / "config.json").is_file():
        from barrierflow.training.lerobot_data import read_json_file

        data = read_json_file(path / "config.json", "run config")
        if data.get("env", {}).get("task") != "maze2d":
            return None
        return from_dict(Recipe, data), path, path / "eval"
    if path.is_dir():
        return None
    try:
        recipe = load_recipe(target)
    except ConfigError:
        return None
    if recipe.env.task != "maze2d":
        return None
    return recipe, None, Path("runs") / recipe.name / "eval"


def run_maze(args: argparse.Namespace, recipe, checkpoint: Path | None, out: Path) -> int:
    """Evaluate, print the table (or ``--json``), write the result files."""
    from barrierflow.config import Recipe, from_dict, to_dict
    from barrierflow.config.base import apply_overrides
    from barrierflow.evaluation.maze import evaluate_maze, format_table, json_summary, write_outputs

    given = {"--workers": args.workers != 1, "--batch": args.batch != 1, "--video": bool(args.video),
             "--resume": args.resume, "--overwrite": args.overwrite, "--lerobot-dir": args.lerobot_dir is not None}
    if any(given.values()):
        raise ValueError(f"{', '.join(k for k, v in given.items() if v)}: not options of the Maze2D planning "
                         "benchmark (it plans from start to goal, one trial after another, and rewrites --out)")
    recipe = from_dict(Recipe, apply_overrides(to_dict(recipe), args.overrides))
    section = recipe.eval
    checkpoint = checkpoint or shipped_planner(Path(section.get("checkpoint", "checkpoints/maze2d")), args.run)
    modes = list(args.modes or section.get("modes") or MAZE_MODES)
    episodes = args.episodes if args.episodes is not None else int(section.get("episodes", 100))
    seed = args.seed if args.seed is not None else int(section.get("seed", 1000))
    if episodes < 1 or seed < 0:
        raise ValueError(f"--episodes={episodes}, --seed={seed}: expected at least 1 trial and a seed >= 0")
    out = Path(args.out) if getattr(args, "out", None) else out
    result = evaluate_maze(recipe, checkpoint, modes, episodes, seed, progress=not args.no_progress)
    paths = write_outputs(result, out)
    if args.json:
        print(json.dumps(json_summary(result)))
    else:
        print(f"{recipe.name}: {episodes} trials per method, seeds {seed}..{seed + episodes - 1}, "
              f"H = {result['horizon']}, {result['steps']} steps, checkpoint {checkpoint}")
        print(format_table(result))
        print(f"results: {paths['results']}\nfigure: {paths['figure']}\nreport: {paths['report']}")
    return 0


def shipped_planner(rel: Path, target: str) -> Path:
    """The recipe's planner checkpoint, looked up as the arm recipes' checkpoints are
    (:func:`~barrierflow.evaluation.plan.checkpoint_candidates`); the path itself where none exists."""
    from barrierflow.config.recipe import recipe_path
    from barrierflow.evaluation.plan import checkpoint_candidates

    return next((c for c in checkpoint_candidates(rel, recipe_path(target)) if c.exists()), rel)
