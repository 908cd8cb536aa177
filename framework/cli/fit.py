"""``barrierflow fit RECIPE [--set key=value ...] [--dataset DIR] [--out DIR] [--devices N]
[--resume]``: train the recipe's policy on a LeRobotDataset.

Output directory (default ``runs/<recipe>``)::

    config.json                         resolved recipe (after --set overrides)
    log.mcap                            MCAP log (/config, /train, /val, /events); open in Foxglove
    log.resume-step_XXXXXX[-k].mcap     one more log per resumed segment (k: resumed again from it)
    checkpoints/step_XXXXXX/            model.safetensors, optimizer.safetensors,
                                        rng.safetensors, state.json (atomic; newest kept)
    summary.json                        steps, wall time, final loss and metrics

A run directory belongs to one run: an existing one is refused unless ``--resume`` (continue
it) or ``--overwrite`` (replace it) is given; ``--resume`` refuses a folder without a checkpoint
and a recipe that differs from the run's ``config.json`` except in the keys of ``RESUME_SAFE``
(:mod:`barrierflow.training.fit`). The dataset must be for the recipe's robot. Every check runs
before the data is loaded.

Several processes: ``--devices N`` spawns N local workers (gloo on CPU, NCCL on GPUs);
equivalently ``torchrun --nproc-per-node N -m barrierflow.cli.main fit RECIPE``. The batch
size is per process. Resuming needs the same number of processes.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from barrierflow.cli.common import add_overrides, plain_help


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``fit`` sub-command."""
    p = sub.add_parser(
        "fit",
        help="train a recipe's policy on a LeRobotDataset",
        description=plain_help(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("recipe", help="recipe name in recipes/ or a YAML path")
    add_overrides(p, "train.steps=500")
    p.add_argument("--dataset", help="LeRobotDataset root (overrides train.dataset)")
    p.add_argument("--out", help="output directory (default: runs/<recipe name>)")
    p.add_argument("--devices", type=int, help="processes for DDP (overrides train.devices)")
    p.add_argument(
        "--resume", action="store_true", help="continue from the newest checkpoint in --out"
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing run in --out")
    p.add_argument("--no-progress", action="store_true", help="no console progress bar")
    p.set_defaults(func=run)


def _overrides(args: argparse.Namespace) -> list[str]:
    extra = list(args.overrides)
    if args.dataset:
        extra.append(f"train.dataset={json.dumps(str(args.dataset))}")
    if args.devices is not None:
        extra.append(f"train.devices={args.devices}")
    if args.no_progress:
        extra.append("train.progress=false")
    return extra


def run(args: argparse.Namespace) -> int:
    """Validate the recipe, then train in this process or in ``devices`` spawned workers."""
    from barrierflow.config import load_recipe
    from barrierflow.config.policy import policy_type
    from barrierflow.training.fit import fit_recipe, prepare_run_dir, require_checkpoint

    recipe = load_recipe(args.recipe, _overrides(args))
    out = Path(args.out or Path("runs") / recipe.name)
    registered = policy_type(recipe.policy.type)
    if registered.fit is not None:  # a policy that trains on its own data (the Maze2D planner)
        if args.resume:
            require_checkpoint(out)
        else:  # an earlier run is kept unless --overwrite, as for the Trainer's runs
            prepare_run_dir(out, recipe, False, args.overwrite)
        _print_summary(registered.run_fit(recipe, out, args.resume))
        return 0
    if recipe.train.dataset is None:
        raise ValueError(
            "no dataset: pass --dataset DIR or set train.dataset in the recipe "
            "(make one with `barrierflow collect RECIPE --out DIR`)"
        )
    if int(os.environ.get("RANK", 0)) == 0:
        prepare_run_dir(out, recipe, args.resume, args.overwrite)
    world = int(os.environ.get("WORLD_SIZE", 1))
    if recipe.train.devices > 1 and world == 1:
        from barrierflow.training import distributed

        distributed.spawn(fit_recipe, recipe.train.devices, recipe, str(out), args.resume)
        summary = json.loads((out / "summary.json").read_text())
    else:
        summary = fit_recipe(recipe, str(out), args.resume)
    if summary is not None:
        _print_summary(summary)
    return 0


def _print_summary(summary: dict) -> None:
    print(json.dumps({k: summary[k] for k in ("steps", "seconds", "final_loss", "out")}))


if __name__ == "__main__":  # pragma: no cover - torchrun entry: python -m barrierflow.cli.fit
    from barrierflow.cli.main import main

    sys.exit(main(["fit", *sys.argv[1:]]))
