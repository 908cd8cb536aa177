"""``barrierflow fit recipes/maze2d.yaml``: train the Maze2D planner with the project's Trainer."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from barrierflow.config.recipe import Recipe


def fit_planner(recipe: Recipe, out: str | Path, resume: bool = False) -> dict[str, Any]:
    """Train on ``recipe.train.dataset``; writes the run directory and, at its root, the
    planner checkpoint (``planner.json`` + ``model.safetensors``) that ``eval`` loads."""
    import torch

    from barrierflow.config import to_dict
    from barrierflow.policies.planner.data import PlanDataset, load_episode_positions, position_bounds
    from barrierflow.policies.planner.module import PlannerModule, save_planner
    from barrierflow.training import ProgressBar, Trainer
    from barrierflow.training.checkpoint import write_json_atomic
    from barrierflow.training.fit import optim_settings
    from barrierflow.training.mcap_logger import MCAPLogger
    from barrierflow.training.serialize import seed_everything

    tc, pc = recipe.train, recipe.policy
    if tc.dataset is None:
        raise ValueError("train.dataset: set it or pass --dataset (make one: `barrierflow collect maze2d --out DIR`)")
    seed_everything(tc.seed)
    episodes = load_episode_positions(tc.dataset, recipe.dataset.repo_id or "barrierflow/maze2d")
    n_val = max(1, round(tc.val_fraction * len(episodes))) if tc.val_fraction > 0 and len(episodes) > 1 else 0
    train_eps, val_eps = episodes[: len(episodes) - n_val], episodes[len(episodes) - n_val :]
    low, high = position_bounds(episodes)
    module = PlannerModule(pc.chunk_size, low, high, pc.channels, pc.fold)
    train = PlanDataset(train_eps, pc.chunk_size, length=tc.steps * tc.batch_size * tc.accumulate, seed=tc.seed)
    val = None
    if n_val:
        val = PlanDataset(val_eps, pc.chunk_size, length=tc.val_batches * tc.batch_size, seed=tc.seed + 1)
    out_dir = Path(out)
    out_dir.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out_dir / "config.json", to_dict(recipe))
    logger = MCAPLogger(out_dir / ("log.resume.mcap" if resume else "log.mcap"))
    logger.log_config(to_dict(recipe))
    trainer = Trainer(
        max_steps=tc.steps, out_dir=out_dir, batch_size=tc.batch_size, accumulate=tc.accumulate,
        precision=tc.precision, grad_clip=tc.grad_clip, val_every=tc.val_every, val_batches=tc.val_batches,
        checkpoint_every=tc.checkpoint_every, keep_checkpoints=tc.keep_checkpoints,
        callbacks=[ProgressBar(every=max(1, tc.log_every // 2))] if tc.progress else [],
        logger=logger, log_every=tc.log_every, seed=tc.seed, num_workers=tc.num_workers, device="cpu",
        optim=optim_settings(tc, module.optim),
    )
    try:
        result = trainer.fit(module, train, val, resume=resume)
        if val is not None:
            trainer.validate(module, val)
    finally:
        logger.close()
    steps = sorted({pc.num_steps, int(recipe.eval.get("fast_steps", pc.num_steps))})
    save_planner(module, out_dir, {"validated_steps": steps, "train_steps": trainer.step, "episodes": len(episodes)})
    summary = {
        **result, "out": str(out_dir), "val": trainer.val_history[-1] if trainer.val_history else None,
        "threads": torch.get_num_threads(),
    }
    write_json_atomic(out_dir / "summary.json", summary)
    return summary
