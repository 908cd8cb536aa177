"""``barrierflow eval RUN_DIR``: closed-loop MuJoCo rollouts of a trained policy, side by side
without a safety filter, with CBF-FM inside the denoising loop and with the post-hoc E2E-CBF.

Writes ``RUN_DIR/eval/results.json`` (summary + every episode) and ``RUN_DIR/eval/eval.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
from pathlib import Path

from barrierflow.cli.common import add_overrides

MODES = ("none", "cbf_fm", "e2e_cbf", "cbf_fm+e2e")
DEFAULT_MODES = ("none", "cbf_fm", "e2e_cbf")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="roll a trained policy out in MuJoCo with and without safety filters")
    p.add_argument("run", help="a `barrierflow fit` output directory")
    p.add_argument("--episodes", type=int, default=10, help="episodes per safety mode (default 10)")
    p.add_argument("--seed", type=int, default=1000, help="first episode seed (training data used 0..)")
    p.add_argument("--modes", nargs="+", choices=MODES, default=list(DEFAULT_MODES), help="safety modes to compare")
    p.add_argument("--lerobot-dir", help="a saved LeRobot policy directory (policy types pi0/pi05/smolvla)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_overrides(p, "safety.alpha=2.0")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from barrierflow.config import Recipe, from_dict
    from barrierflow.config.base import apply_overrides
    from barrierflow.evaluation import Safety, evaluate, summarize
    from barrierflow.evaluation.rollout import episode_dicts
    from barrierflow.sim.collect import make_env
    from barrierflow.sim.robots import get_robot

    run_dir = Path(args.run)
    config = run_dir / "config.json"
    if not config.is_file():
        raise ValueError(f"run={str(run_dir)!r}: no config.json; expected a `barrierflow fit` output directory")
    if args.episodes < 1:
        raise ValueError(f"--episodes={args.episodes}: expected at least 1")
    recipe = from_dict(Recipe, apply_overrides(json.loads(config.read_text()), args.overrides))
    policy = _load_policy(recipe, run_dir, args.lerobot_dir)
    kin = get_robot(recipe.env.robot).kinematics()
    cbf = dataclasses.replace(recipe.safety, method="cbf_fm").build(kin)
    e2e = dataclasses.replace(recipe.safety, method="e2e_cbf", dt=1.0 / recipe.env.fps).build(kin)
    safety = {
        "none": Safety([]),
        "cbf_fm": Safety([cbf]),
        "e2e_cbf": Safety([], e2e),
        "cbf_fm+e2e": Safety([cbf], e2e),
    }
    env = make_env(recipe)
    n_action_steps = recipe.policy.n_action_steps or recipe.policy.chunk_size
    seeds = list(range(args.seed, args.seed + args.episodes))
    results = evaluate(
        env, policy, {m: safety[m] for m in args.modes}, seeds, n_action_steps, recipe.policy.num_steps,
        progress=not args.no_progress,
    )
    summary = summarize(results)
    out = run_dir / "eval"
    out.mkdir(exist_ok=True)
    tmp = out / ".results.json.tmp"
    tmp.write_text(json.dumps({"summary": summary, "episodes": episode_dicts(results)}, indent=1))
    os.replace(tmp, out / "results.json")
    _plot(summary, out / "eval.png", recipe.name)
    if args.json:
        print(json.dumps({"rows": summary}))
    else:
        print(f"{recipe.name}: {args.episodes} episodes per mode, seeds {seeds[0]}..{seeds[-1]}")
        print(f"{'mode':<9} {'safety':>7} {'success':>8} {'safe&succ':>9} {'min h':>9} {'ms/chunk':>9}")
        for r in summary:
            print(
                f"{r['mode']:<9} {r['safety']:>7.0%} {r['success']:>8.0%} {r['safe_success']:>9.0%} "
                f"{r['mean_min_h']:>9.4f} {r['ms_per_chunk']:>9.1f}"
            )
        print(f"results: {out / 'results.json'}\nplot: {out / 'eval.png'}")
    return 0


def _load_policy(recipe, run_dir: Path, lerobot_dir: str | None):
    if recipe.policy.type == "native":
        from barrierflow.policies.native.module import load_native_policy

        return load_native_policy(run_dir)
    if lerobot_dir is None:
        raise ValueError(f"policy.type={recipe.policy.type!r}: pass --lerobot-dir with the saved LeRobot policy")
    from barrierflow.policies import from_lerobot

    return from_lerobot(lerobot_dir)


def _plot(summary: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    modes = [r["mode"] for r in summary]
    fig, ax = plt.subplots(figsize=(6, 3.2))
    width = 0.38
    xs = range(len(modes))
    ax.bar([x - width / 2 for x in xs], [100 * r["safety"] for r in summary], width, label="safety %")
    ax.bar([x + width / 2 for x in xs], [100 * r["success"] for r in summary], width, label="success %")
    ax.set_xticks(list(xs), modes)
    ax.set_ylim(0, 105)
    ax.set_title(f"{title}: closed-loop MuJoCo evaluation")
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
