"""Entry point run in each spawned DDP process (must be importable by the children)."""

from __future__ import annotations

import os
from pathlib import Path

import torch
from safetensors.torch import save_file
from tiny import DictData, Regressor

from barrierflow.training import Trainer


def train(out: str, steps: int, batch_size: int) -> None:
    """Train the deterministic regressor; each rank saves its final parameters."""
    torch.manual_seed(0)
    module = Regressor(noisy=False)
    trainer = Trainer(max_steps=steps, out_dir=out, batch_size=batch_size, checkpoint_every=2)
    trainer.fit(module, DictData())
    rank = os.environ.get("RANK", "0")
    params = {k: v.detach().clone() for k, v in module.state_dict().items()}
    save_file(params, str(Path(out) / f"params_rank{rank}.safetensors"))


def reduce_metrics(out: str) -> None:
    """Each rank averages rank-dependent metrics and gathers a rank-dependent tensor; rank 0 writes
    what it got (the collectives of a Trainer step, outside the Trainer)."""
    import json

    from barrierflow.training import distributed

    rank, world = distributed.init()
    means = distributed.all_mean({"loss": float(rank + 1), "grad_norm": 10.0 * rank})
    gathered = distributed.gather_tensors({"x": torch.full((2,), float(rank), dtype=torch.float64)})
    if rank == 0:
        record = {"world": world, "means": means, "gathered": {k: v.tolist() for k, v in gathered.items()},
                  "device": str(distributed.collective_device())}
        (Path(out) / "reduced.json").write_text(json.dumps(record))
