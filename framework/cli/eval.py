"""``barrierflow eval RUN_DIR|RECIPE``: closed-loop rollouts of a trained policy, side by side
without a safety filter, with CBF-FM inside the denoising loop and with the post-hoc E2E-CBF.

``RUN_DIR`` is a ``barrierflow fit`` output directory (its ``config.json`` is the recipe, ``--set``
overrides apply). ``RECIPE`` (a YAML path or a name in ``recipes/``) evaluates the checkpoint
shipped for it: ``eval.checkpoint`` in the recipe, else ``checkpoints/<recipe name>/``, laid out
like a run directory; a relative path is looked up in the current directory, then in the
project the recipe belongs to. The recipe's ``eval`` section may also set ``episodes``, ``seed``
and ``modes`` (command-line options win).

Writes to ``--out`` (default ``RUN_DIR/eval`` or ``runs/<recipe>/eval``): ``episodes.jsonl``
(every finished episode, appended as it ends), ``results.json`` (summary rows + episodes,
replaced atomically after each episode, ``"complete": true`` at the end), ``eval.png`` (rates
with Wilson 95 % intervals), ``traces.png`` (h and tracking error over time per mode) and, with
``--video SEED ...``, ``videos/seed_<SEED>.mp4`` with one panel per mode. Ctrl-C keeps every
finished episode in both files; ``--resume`` (same command) runs only the episodes still missing. An earlier
evaluation in ``--out`` is kept: ``--overwrite`` replaces it.

``--workers K`` runs episodes in K spawned processes. Each episode runs with one torch thread
and fresh safety plugins, seeded by its seed: per-episode results (executed actions included)
are identical for every K and on every rerun; only the timings differ (and grow with K on a
machine with fewer than K free cores).

``--batch N`` steps N episodes of one mode in lockstep (N envs) and samples their chunks in one
batched call; a finished episode drops out of its batch (default 1: one episode at a time). The
batches are N consecutive seeds of a mode; with ``--workers K`` each worker plays whole batches.
Each episode draws its noise from its own seed's generator, so a seed's episode is the same
under every N up to float32 rounding: the policy's matrix products round differently for
another number of rows (~1e-6 of a velocity), which a closed loop may amplify; for a given N the
results stay identical for every K and rerun. ``chunk_ms`` is each batched call's time divided
by the episodes it planned for.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any

from barrierflow.cli.common import add_overrides, plain_help
from barrierflow.evaluation.plan import DEFAULT_MODES

FRAMES = ".frames"  # video frames of filmed episodes, until their video is made


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``eval`` sub-command."""
    p = sub.add_parser(
        "eval",
        help="roll a trained policy out in MuJoCo with and without safety filters",
        description=plain_help(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("run", help="a `barrierflow fit` output directory, or a recipe (its shipped checkpoint)")
    p.add_argument("--episodes", type=int, help="episodes per safety mode (default 10)")
    p.add_argument("--seed", type=int, help="first episode seed (default 1000; training data used 0..)")
    p.add_argument("--modes", nargs="+", help=f"safety modes to compare (default {' '.join(DEFAULT_MODES)}; maze2d: "
                   "none cbf_fm safediffuser_ros safediffuser_res safediffuser_tvs safeflowmatcher)")
    p.add_argument("--workers", type=int, default=1, help="episodes in parallel processes (default 1)")
    p.add_argument("--batch", type=int, default=1, metavar="N",
                   help="episodes of one mode in lockstep, chunks sampled in one batched call (default 1)")
    p.add_argument("--video", type=int, nargs="+", default=[], metavar="SEED", help="seeds to film, modes side by side")
    p.add_argument("--video-format", choices=("mp4", "gif"), default="mp4", help="video container (default mp4)")
    p.add_argument("--out", help="output directory (default RUN_DIR/eval, or runs/<recipe>/eval)")
    p.add_argument("--resume", action="store_true", help="keep the finished episodes in --out, run the rest")
    p.add_argument("--overwrite", action="store_true", help="replace an earlier evaluation in --out")
    p.add_argument("--lerobot-dir", help="a saved LeRobot policy directory (policy types pi0/pi05/smolvla)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_overrides(p, "safety.alpha=2.0")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Check everything, run the episodes (streaming results to disk), then plot and report."""
    from barrierflow.cli.eval_maze import maze_target, run_maze

    maze = maze_target(args.run)  # the Maze2D planning benchmark has its own protocol (plans, not rollouts)
    if maze is not None:
        return run_maze(args, *maze)
    from barrierflow.config import to_dict
    from barrierflow.evaluation.checks import check_policy_matches, check_policy_overrides
    from barrierflow.evaluation.plan import eval_plan, resolve_source
    from barrierflow.evaluation.results import check_output
    from barrierflow.evaluation.runner import EpisodeRunner, EvalSpec, load_policy
    from barrierflow.evaluation.worlds import build_world
    from barrierflow.sim.barriers import h_unit

    recipe, checkpoint, trained, default_out = resolve_source(args.run, args.overrides)
    out = Path(args.out) if args.out else default_out
    check_output(out, args.resume, args.overwrite)
    modes, seeds = eval_plan(recipe, args.modes, args.episodes, args.seed, args.workers, args.video, args.batch)
    world = build_world(recipe)
    unit = h_unit(world.env.unwrapped.barriers)  # of the h the simulator measures
    runner = None
    try:
        policy = load_policy(recipe, checkpoint, args.lerobot_dir)
        check_policy_matches(policy, recipe, world.env, trained, str(checkpoint))
        check_policy_overrides(args.overrides, recipe, policy, trained)
        spec = EvalSpec(to_dict(recipe), str(checkpoint), args.lerobot_dir, tuple(args.video), str(out / FRAMES))
        runner = EpisodeRunner(spec, world, policy)
        runner.preflight(modes, seeds[0])
        results = _run_streaming(spec, recipe.name, modes, seeds, args, out, runner if args.workers == 1 else None)
    finally:
        if runner is not None:
            runner.close()
        world.close()
    rows = results["rows"]
    videos = _media(results["episodes"], rows, out, recipe, args, modes, unit)
    shutil.rmtree(out / FRAMES, ignore_errors=True)
    if args.json:
        print(json.dumps({"recipe": recipe.name, "rows": rows}))
    else:
        _print_table(recipe.name, rows, seeds, out, videos)
    return 0


def _run_streaming(spec, name, modes, seeds, args, out: Path, runner) -> dict[str, Any]:
    from barrierflow.evaluation.results import ResultsWriter, clear_evaluation
    from barrierflow.evaluation.runner import evaluate, frames_path

    header = {
        "recipe": name,
        "checkpoint": spec.checkpoint,
        "modes": modes,
        "seeds": seeds,
        "workers": args.workers,
        "batch": args.batch,
        "overrides": list(args.overrides),
    }
    if args.overwrite:  # every check passed: the earlier evaluation goes, plots and videos included
        clear_evaluation(out)
    writer = ResultsWriter(out, header, resume=args.resume)
    # an episode to film whose frames are gone (finished before --resume) runs again: same result
    frames = out / FRAMES
    writer.episodes = [
        e for e in writer.episodes if e.seed not in spec.video_seeds or frames_path(frames, e.mode, e.seed).is_file()
    ]
    try:
        episodes = evaluate(
            spec, modes, seeds, args.workers, runner, on_result=writer.add, progress=not args.no_progress,
            done=writer.episodes, batch=args.batch,
        )
    except KeyboardInterrupt:
        print(
            f"eval interrupted: {len(writer.episodes)} finished episodes kept in {writer.jsonl} and {writer.results}; "
            "continue with the same command and --resume",
            file=sys.stderr,
        )
        raise
    return {"rows": writer.finish(episodes), "episodes": episodes}


def _media(episodes, rows, out: Path, recipe, args, modes, h_unit: str | None) -> list[Path]:
    from barrierflow.evaluation.media import plot_rates, plot_traces, side_by_side_video

    plot_rates(rows, out / "eval.png", recipe.name)
    plot_traces(episodes, out / "traces.png", recipe.env.fps, tuple(args.video), h_unit)
    videos = []
    for seed in args.video:
        eps = [next(e for e in episodes if e.seed == seed and e.mode == m) for m in modes]
        video = out / "videos" / f"seed_{seed}.{args.video_format}"
        videos.append(side_by_side_video(out / FRAMES, seed, eps, video, recipe.env.fps))
    return videos


def _print_table(name: str, rows: list[dict[str, Any]], seeds: list[int], out: Path, videos: list[Path]) -> None:
    def pct(r: dict[str, Any], key: str) -> str:
        lo, hi = r[f"{key}_ci"]
        return f"{r[key]:.0%} [{lo:.0%},{hi:.0%}]"

    print(f"{name}: {len(seeds)} episodes per mode, seeds {seeds[0]}..{seeds[-1]} (95 % Wilson intervals)")
    print(f"{'mode':<13} {'safety':>13} {'success':>15} {'safe&succ':>9} {'min h':>9} "
          f"{'ms/chunk p50/p95':>17} {'filter ms p50/p99':>17} {'track mm':>8}")
    for r in rows:
        print(
            f"{r['mode']:<13} {pct(r, 'safety'):>13} {pct(r, 'success'):>15} {r['safe_success']:>9.0%} "
            f"{r['mean_min_h']:>+9.4f} {r['ms_per_chunk_p50']:>8.1f}/{r['ms_per_chunk_p95']:<8.1f} "
            f"{r['filter_ms_per_chunk_p50']:>8.1f}/{r['filter_ms_per_chunk_p99']:<8.1f} "
            f"{1e3 * r['max_tracking_error']:>8.1f}"
        )
        for scenario, s in r["by_scenario"].items():
            print(f"  {scenario:<11} {pct(s, 'safety'):>13} {pct(s, 'success'):>15} {s['safe_success']:>9.0%}  "
                  f"(n={s['episodes']})")
    if len(rows) > 1:
        first = rows[0]["mode"]
        pairs = [f"{r['mode']} {p['only_this']} vs {p['only_other']} (p = {p['p_value']:.2f})"
                 for r in rows[1:] for p in [r["paired_success"][first]]]
        print(f"paired success against {first} on the same seeds (solved only by the mode vs only by {first}, "
              f"sign test): " + "; ".join(pairs))
    print(f"results: {out / 'results.json'} (episodes: {out / 'episodes.jsonl'})\nplots: {out / 'eval.png'}, "
          f"{out / 'traces.png'}")
    if videos:
        print("videos: " + ", ".join(str(v) for v in videos))
