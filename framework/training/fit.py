"""Train a recipe's policy into a run directory: what ``barrierflow fit`` calls.

Run directory layout::

    config.json                         resolved recipe
    log.mcap                            MCAP log (/config, /train, /val, /events); open in Foxglove
    log.resume-step_XXXXXX[-k].mcap     one more log per resumed segment (k: resumed again from it)
    checkpoints/step_XXXXXX/            model.safetensors, optimizer.safetensors,
                                        rng.safetensors, state.json (atomic; newest kept)
    summary.json                        steps, wall time, final loss and metrics

A run directory belongs to one run (:func:`prepare_run_dir`): resuming refuses a recipe that
differs from the run's ``config.json`` except in the keys of :data:`RESUME_SAFE`, and a
weights-only export (``barrierflow export``: no optimizer state). The policy
module comes from the registry (:mod:`barrierflow.config.policy`), never from a type name here.
"""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path
from typing import Any

from barrierflow.config import Recipe, from_dict, to_dict
from barrierflow.config.policy import policy_type
from barrierflow.training.callbacks import Callback
from barrierflow.training.module import OptimSettings

#: recipe keys a resume may change: how long to train and what is logged, validated and
#: kept, not what is trained or how (``train.steps`` stretches the cosine decay from the
#: current step). ``safety``/``eval``/``description`` are not used by ``fit``.
RESUME_SAFE = (
    "description",
    "eval",
    "safety",
    "train.steps",
    "train.progress",
    "train.log_every",
    "train.val_every",
    "train.val_batches",
    "train.checkpoint_every",
    "train.keep_checkpoints",
    "train.num_workers",
    "train.cache",
    "train.stream_cache_mb",
    "train.stream_decoded_mb",
    "train.prefetch",
)


def cache_in_memory(cache: bool | str, meta: Any) -> bool:
    """``train.cache`` resolved for dataset ``meta``: ``auto`` streams image datasets (their decoded frames would
    grow memory with the frames) and caches the rest, and videos, which streaming does not read."""
    if cache != "auto":
        return bool(cache)
    return not meta.image_keys or bool(meta.video_keys)


def optim_settings(train: Any, defaults: OptimSettings) -> OptimSettings:
    """The recipe's optimiser settings (``train.lr``, ``weight_decay``, warm-up, cosine decay over
    the remaining steps) on top of a module's own ``defaults`` (betas, eps, ...)."""
    decay = max(1, train.steps - train.warmup_steps) if train.cosine_decay else 0
    return dataclasses.replace(
        defaults, lr=train.lr, weight_decay=train.weight_decay, warmup_steps=train.warmup_steps, decay_steps=decay
    )


def prepare_run_dir(out: Path, recipe: Recipe, resume: bool, overwrite: bool) -> None:
    """Refuse to mix runs in ``out`` (see the module docstring); ``overwrite`` empties it."""
    from barrierflow.training import checkpoint as ckpt
    from barrierflow.training.lerobot_data import read_json_file

    if resume and overwrite:
        raise ValueError("--resume and --overwrite exclude each other")
    ckpt.check_writable(out, "--out")
    if not (out.is_dir() and any(out.iterdir())):
        if resume:
            require_checkpoint(out)
        return
    if overwrite:
        if not any((out / n).exists() for n in ("config.json", "checkpoints", "log.mcap")):
            raise ValueError(f"--overwrite: {str(out)!r} is not a `barrierflow fit` run; refusing to delete it")
        shutil.rmtree(out)
        return
    if not resume:
        raise ValueError(
            f"--out {str(out)!r} already holds a run; pass --resume to continue it or --overwrite to replace it"
        )
    if not (out / "config.json").is_file():
        raise ValueError(f"--resume: {str(out)!r} is not empty but has no config.json (not a `barrierflow fit` run)")
    found = require_checkpoint(out)
    ckpt.require_training_state(found, ckpt.read_state(found))
    old = read_json_file(out / "config.json", "--resume: run config")
    diffs = recipe_differences(_typed(old), to_dict(recipe))
    if diffs:
        raise ValueError(
            f"--resume: the recipe differs from {str(out / 'config.json')!r} in " + "; ".join(diffs)
            + f". Only {', '.join(RESUME_SAFE)} may change on resume; start a new --out (or --overwrite)"
        )


def require_checkpoint(out: Path) -> Path:
    """The newest valid checkpoint of the run in ``out``, for ``--resume``; a ValueError naming the folder when
    there is none, so that a mistyped ``--out`` never silently restarts the training from step 0."""
    from barrierflow.training import checkpoint as ckpt

    found = ckpt.latest_checkpoint(out) if out.is_dir() else None
    if found is not None:
        return found
    where = "does not exist" if not out.exists() else "holds no checkpoint (checkpoints/step_XXXXXX/state.json)"
    fresh = (
        "pass --overwrite instead of --resume to start the run again from step 0"
        if (out / "config.json").is_file()
        else "run without --resume to start a fresh run"
    )
    raise ValueError(f"--resume: no earlier run to resume in {str(out)!r}: it {where}; {fresh}")


def _typed(config: Any) -> Any:
    """A run's config.json as the current Recipe would write it (older runs: the policy's
    former flat fields dropped); as-is when it no longer parses (every key then differs)."""
    try:
        return to_dict(from_dict(Recipe, config))
    except (ValueError, TypeError):
        return config


def recipe_differences(old: Any, new: Any, path: str = "") -> list[str]:
    """``key: old -> new`` for every differing value outside ``RESUME_SAFE``."""
    if path in RESUME_SAFE:
        return []
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for key in sorted(set(old) | set(new)):
            sub = f"{path}.{key}" if path else key
            out += recipe_differences(old.get(key), new.get(key), sub)
        return out
    if isinstance(old, list | tuple) and isinstance(new, list | tuple):
        old, new = list(old), list(new)
    return [] if old == new else [f"{path}: {old!r} -> {new!r}"]


def check_dataset_robot(recipe: Recipe, meta: Any) -> None:
    """The dataset must be recorded on the recipe's robot (``env.robot``), with its joints."""
    robot = recipe.env.robot
    if not robot:
        return
    from barrierflow.sim.robots import get_robot

    spec = get_robot(robot)
    where = f"train.dataset={str(meta.root)!r}"
    if meta.robot_type and meta.robot_type != robot:
        raise ValueError(
            f"{where} was recorded on robot {meta.robot_type!r}, but recipe {recipe.name!r} is for "
            f"env.robot={robot!r}; use the {meta.robot_type} recipe or a {robot} dataset"
        )
    shape = list(meta.features.get("action", {}).get("shape", ()))
    if shape != [spec.dof]:
        raise ValueError(f"{where}: action shape {shape}, robot {robot!r} has {spec.dof} action dimensions")


def log_name(out_dir: Path, checkpoint: Path | None) -> str:
    """``log.mcap`` for a new run, ``log.resume-<checkpoint>[-k].mcap`` for a continuation."""
    if checkpoint is None and not (out_dir / "log.mcap").exists():
        return "log.mcap"
    stem = f"log.resume-{checkpoint.name if checkpoint else 'step_000000'}"
    name, k = f"{stem}.mcap", 1
    while (out_dir / name).exists():
        k += 1
        name = f"{stem}-{k}.mcap"
    return name


class CheckpointEvents(Callback):
    """Logs a ``checkpoint`` event per checkpoint, so the log names them (rank 0)."""

    def __init__(self, logger: Any) -> None:
        self.logger = logger

    def on_checkpoint(self, trainer: Any, module: Any, path: Any, step: int) -> None:
        self.logger.log_event("checkpoint", {"step": step, "path": str(path)})


def build_module(recipe: Recipe, meta: Any) -> Any:
    """The registered PolicyModule of ``recipe.policy`` for the dataset ``meta`` describes."""
    return policy_type(recipe.policy.type).build_module(recipe.policy, meta)


def fit_recipe(recipe: Recipe, out: str | Path, resume: bool) -> dict[str, Any] | None:
    """Train one process's share of ``recipe`` into ``out``; rank 0 writes config, logs,
    checkpoints and ``summary.json`` and returns the summary (other ranks return None).

    Args:
        recipe: the resolved recipe (``train.dataset`` set).
        out: the run directory (checked beforehand with :func:`prepare_run_dir`).
        resume: continue from the newest checkpoint in ``out``.

    Returns:
        The run summary (steps, seconds, final_loss, out, world_size, val, threads) on rank 0.
    """
    import torch

    from barrierflow.training import ProgressBar, Trainer, distributed
    from barrierflow.training.checkpoint import latest_checkpoint, write_json_atomic
    from barrierflow.training.lerobot_data import CachedDataset, load_datasets, open_metadata
    from barrierflow.training.mcap_logger import MCAPLogger
    from barrierflow.training.serialize import seed_everything
    from barrierflow.training.streaming import streamed_datasets

    tc = recipe.train
    if tc.dataset is None:
        raise ValueError(
            "no dataset: pass --dataset DIR or set train.dataset in the recipe "
            "(make one with `barrierflow collect RECIPE --out DIR`)"
        )
    rank, world = distributed.init()
    out_dir = Path(out)
    seed_everything(tc.seed)  # identical initial weights on every rank
    repo_id = tc.repo_id or (getattr(recipe.dataset, "repo_id", "") or None)
    meta = open_metadata(tc.dataset, repo_id)
    check_dataset_robot(recipe, meta)
    checkpoint = latest_checkpoint(out_dir) if resume else None
    module = build_module(recipe, meta)
    cached = cache_in_memory(tc.cache, meta)
    if cached:
        train, val = load_datasets(meta, module.delta_indices(), tc.val_fraction)
        train, val = CachedDataset(train), (CachedDataset(val) if val is not None else None)
    else:
        train, val = streamed_datasets(meta, module.delta_indices(), tc.val_fraction, tc.stream_cache_mb,
                                       tc.stream_decoded_mb)
    logger = None
    callbacks: list[Any] = []
    if rank == 0:
        out_dir.mkdir(parents=True, exist_ok=True)
        write_json_atomic(out_dir / "config.json", to_dict(recipe))
        logger = MCAPLogger(out_dir / log_name(out_dir, checkpoint))
        logger.log_config(to_dict(recipe))
        callbacks.append(CheckpointEvents(logger))
        if tc.progress:
            callbacks.append(ProgressBar(every=max(1, tc.log_every // 2)))
    trainer = Trainer(
        max_steps=tc.steps,
        out_dir=out_dir,
        batch_size=tc.batch_size,
        accumulate=tc.accumulate,
        precision=tc.precision,
        grad_clip=tc.grad_clip,
        val_every=tc.val_every,
        val_batches=tc.val_batches,
        checkpoint_every=tc.checkpoint_every,
        keep_checkpoints=tc.keep_checkpoints,
        callbacks=callbacks,
        logger=logger,
        log_every=tc.log_every,
        seed=tc.seed,
        num_workers=tc.num_workers,
        prefetch=tc.prefetch and not cached and tc.num_workers == 0,  # streamed items decode during the step
        optim=optim_settings(tc, module.optim),
    )
    try:
        result = trainer.fit(module, train, val, resume=checkpoint or False)
        if val is not None and (not trainer.val_history or trainer.val_history[-1]["step"] != trainer.step):
            trainer.validate(module, val)
    finally:
        if logger is not None:
            logger.log_event("fit_end", {"step": trainer.step})
            logger.close()
    if rank != 0:
        return None
    summary = {
        **result,
        "out": str(out_dir),
        "world_size": world,
        "val": trainer.val_history[-1] if trainer.val_history else None,
        "threads": torch.get_num_threads(),
    }
    write_json_atomic(out_dir / "summary.json", summary)
    return summary
