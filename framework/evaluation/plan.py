"""What ``barrierflow eval`` evaluates: the recipe and checkpoint a target names, and the
validated safety modes and seeds (library code the CLI calls; it parses and prints)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from barrierflow.config import Recipe

DEFAULT_MODES = ("none", "cbf_fm", "e2e_cbf")
EVAL_KEYS = ("checkpoint", "episodes", "seed", "modes")


def resolve_source(arg: str, overrides: list[str]) -> tuple[Recipe, Path, Recipe | None, Path]:
    """(recipe, checkpoint directory, the recipe the checkpoint was trained with or None,
    default output directory) for a run directory or a recipe."""
    from barrierflow.config import from_dict, load_recipe
    from barrierflow.config.base import apply_overrides
    from barrierflow.config.recipe import recipe_path
    from barrierflow.training.lerobot_data import read_json_file

    path = Path(arg)
    if path.is_dir():
        config = path / "config.json"
        if not config.is_file():
            raise ValueError(f"run={str(path)!r}: no config.json; expected a `barrierflow fit` output directory")
        data = read_json_file(config, "run config")
        return from_dict(Recipe, apply_overrides(data, overrides)), path, from_dict(Recipe, data), path / "eval"
    recipe = load_recipe(arg, overrides)
    checkpoint = shipped_checkpoint(recipe, recipe_path(arg))
    config = checkpoint / "config.json"
    trained = from_dict(Recipe, read_json_file(config, "checkpoint config")) if config.is_file() else None
    return recipe, checkpoint, trained, Path("runs") / recipe.name / "eval"


def checkpoint_candidates(rel: Path, recipe_file: Path) -> list[Path]:
    """Where a recipe's checkpoint path may lie: itself if absolute, else under the current directory, the
    project the recipe file belongs to and barrierflow's own, in that order."""
    from barrierflow.config.recipe import RECIPES_DIR

    if rel.is_absolute():
        return [rel]
    roots = [Path.cwd(), recipe_file.resolve().parent.parent, RECIPES_DIR.parent]
    return list(dict.fromkeys(root / rel for root in roots))


def shipped_checkpoint(recipe: Any, recipe_file: Path) -> Path:
    """The checkpoint directory of a recipe: ``eval.checkpoint`` or ``checkpoints/<name>``."""
    from barrierflow.training.checkpoint import latest_checkpoint

    rel = Path(recipe.eval.get("checkpoint") or Path("checkpoints") / recipe.name)
    candidates = checkpoint_candidates(rel, recipe_file)
    for candidate in candidates:
        if latest_checkpoint(candidate) is not None:
            return candidate
    key = "eval.checkpoint" if recipe.eval.get("checkpoint") else f"the default checkpoints/{recipe.name}"
    raise ValueError(
        f"recipe {recipe.name!r}: no checkpoint for {key} (looked in {[str(c) for c in candidates]}); "
        f"expected a `barrierflow fit` run directory (config.json + checkpoints/step_*/). Train one with "
        f"`barrierflow collect {recipe.name} --out data/{recipe.name}` and `barrierflow fit {recipe.name}`, "
        f"then pass the run directory, or set eval.checkpoint in the recipe"
    )


def eval_plan(
    recipe: Recipe,
    modes: list[str] | None = None,
    episodes: int | None = None,
    seed: int | None = None,
    workers: int = 1,
    video: list[int] | tuple[int, ...] = (),
    batch: int = 1,
) -> tuple[list[str], list[int]]:
    """The safety modes and episode seeds to evaluate, validated before any episode runs.

    Args:
        recipe: the evaluated recipe; its ``eval`` section (``modes``, ``episodes``, ``seed``)
            fills what is not given.
        modes: safety modes (see :data:`barrierflow.evaluation.worlds.MODES`), or None.
        episodes: episodes per mode (default 10), or None.
        seed: the first episode seed (default 1000), or None.
        workers: parallel worker processes (checked to be >= 1).
        video: seeds to film; each must be among the evaluated ones.
        batch: episodes stepped in lockstep (checked to be >= 1).

    Returns:
        ``(modes, seeds)``: every seed is run under every mode.
    """
    from barrierflow.evaluation.worlds import MODES


    unknown = sorted(set(recipe.eval) - set(EVAL_KEYS))
    if unknown:
        raise ValueError(f"eval.{unknown[0]}: unknown key; known keys: {list(EVAL_KEYS)}")
    modes = list(modes or recipe.eval.get("modes") or DEFAULT_MODES)
    bad = [m for m in modes if m not in MODES]
    if bad:
        raise ValueError(f"--modes: unknown mode {bad[0]!r}; expected some of {list(MODES)}")
    if len(set(modes)) != len(modes):
        raise ValueError(f"--modes={modes}: each mode at most once")
    if any(m != "none" for m in modes) and not recipe.safety.barriers:
        raise ValueError(f"--modes={modes}: filtered modes need safety.barriers in the recipe")
    episodes = episodes if episodes is not None else int(recipe.eval.get("episodes", 10))
    first = seed if seed is not None else int(recipe.eval.get("seed", 1000))
    if episodes < 1:
        raise ValueError(f"--episodes={episodes}: expected at least 1")
    if first < 0:
        raise ValueError(f"--seed={first}: expected a seed >= 0 (the simulator's seeds are non-negative)")
    if workers < 1:
        raise ValueError(f"--workers={workers}: expected at least 1")
    if batch < 1:
        raise ValueError(f"--batch={batch}: expected at least 1")
    seeds = list(range(first, first + episodes))
    outside = [s for s in video if s not in seeds]
    if outside:
        raise ValueError(f"--video {outside[0]}: not an evaluated seed; seeds are {seeds[0]}..{seeds[-1]}")
    return modes, seeds
