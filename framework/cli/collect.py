"""``barrierflow collect RECIPE --episodes N --out DIR``: scripted expert -> LeRobotDataset v3."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path

from barrierflow.cli.common import add_overrides, first_ctrl_c_stops


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``collect`` sub-command."""
    p = sub.add_parser(
        "collect",
        help="roll out a scene's scripted expert into a LeRobotDataset v3",
        description="Roll out the recipe's scripted expert in MuJoCo and write a LeRobotDataset "
        "v3 (LeRobot's own writer). Every finished episode is committed: Ctrl-C, a crash or kill -9 "
        "loses at most the episode in progress; --resume repairs an interrupted save and continues.",
    )
    p.add_argument("recipe", help="recipe name in recipes/ or a YAML path")
    p.add_argument("--episodes", type=int, default=None, help="episodes in total (default: recipe)")
    p.add_argument("--out", required=True, help="dataset directory (LeRobot root)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    p.add_argument("--resume", action="store_true", help="append to the dataset in --out")
    add_overrides(p, "env.image_size=[128,128]")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run a collection; returns 130 when interrupted (the dataset stays valid)."""
    if args.episodes is not None and args.episodes < 1:  # before the imports and the progress bar
        raise ValueError(f"--episodes={args.episodes}: expected at least 1")
    from tqdm import tqdm

    from barrierflow.config import load_recipe
    from barrierflow.sim.collect import CollectResult, check_out, collect, episodes_in

    recipe = load_recipe(args.recipe, args.overrides)
    out = Path(args.out).expanduser().resolve()
    resuming = check_out(out, args.overwrite, args.resume)  # before the progress bar
    if recipe.env.task == "maze2d":
        from barrierflow.sim.maze_collect import collect_maze as collect
    total = args.episodes if args.episodes is not None else recipe.dataset.episodes
    have = 0
    if resuming:
        with contextlib.suppress(ValueError):  # a torn info.json: collect's resume repairs it from its copies
            have = episodes_in(out)
    with first_ctrl_c_stops() as stop, tqdm(
        total=total, initial=min(have, total), unit="ep", desc=recipe.name, file=sys.stderr, dynamic_ncols=True,
        disable=args.no_progress or have >= total,  # a resumed dataset with enough episodes: nothing to show
    ) as bar:

        def on_episode(progress: CollectResult) -> None:
            bar.n = min(progress.episodes, total)
            bar.refresh()

        result = collect(
            recipe, args.out, episodes=args.episodes, overwrite=args.overwrite, resume=args.resume, stop=stop,
            on_episode=on_episode,
        )
    for change in result.repaired:
        print(f"--resume: {change}", file=sys.stderr)
    summary = result.as_dict()
    if args.json:
        print(json.dumps(summary))
    elif not result.attempts and not result.interrupted:
        print(f"{summary['root']}: the dataset already has {result.episodes} ≥ {total} episodes: nothing to collect")
    else:
        speed = summary["episodes_per_s"]
        print(
            f"{summary['episodes']} episodes ({summary['new_episodes']} new, "
            f"{summary['frames']} frames) in {summary['root']}; expert success "
            f"{_share(summary['expert_success_rate'])}, episodes violating a barrier "
            f"{_share(summary['violation_rate'])}, {'n/a' if speed is None else f'{speed:.2f}'} episodes/s"
            + (f"; {summary['filtered_episodes']} executed through the safety filter" if result.filtered else "")
        )
    if result.interrupted and result.kept_previous:
        print(f"interrupted before the first new episode: the earlier dataset ({result.episodes} episodes) is kept")
        return 130
    if result.interrupted:
        print(f"interrupted: {result.episodes} episodes saved; continue with --resume")
        return 130
    return 0


def _share(rate: float | None) -> str:
    """A rate as a percentage, ``n/a`` when there was nothing to count."""
    return "n/a" if rate is None else f"{rate:.0%}"
