"""A tiny native policy saved as a `barrierflow fit` run directory, built without collecting or
training (a random network whose action statistics centre it on a pose near the keep-out zone)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch

from barrierflow.config import load_recipe, to_dict
from barrierflow.policies.native.config import NativeConfig
from barrierflow.policies.native.module import NativePolicyModule
from barrierflow.training.checkpoint import save_checkpoint

#: a short, camera-free SO-101 episode: fast to simulate, no rendering
FAST = [
    "env.cameras=[]", "env.max_episode_steps=16", "policy.chunk_size=4", "policy.n_action_steps=4",
    "policy.num_steps=4", "safety.alpha=2.0",
]
#: action mean (degrees, gripper 0..100): the tool hovers at the edge of the zone
CENTRE = [0.0, -20.0, 20.0, 60.0, 0.0, 50.0]


def make_run_dir(root: Path, overrides: list[str] = FAST, seed: int = 0) -> Path:
    """Write config.json + checkpoints/step_000000/ for the so101_pick_place recipe."""
    recipe = load_recipe("so101_pick_place", overrides)
    tiny = {"d_model": 16, "n_layers": 1, "n_heads": 2, "ema_decay": 0.0}  # no EMA: the weights set below sample
    cfg = NativeConfig(**{**dataclasses.asdict(recipe.policy), **tiny})
    spec = {
        "policy": dataclasses.asdict(cfg),
        "action_dim": 6,
        "state_dim": 6,
        "env_dim": 17,
        "image_keys": [f"observation.images.{c}" for c in recipe.env.cameras],
        "image_channels": 3,
        "fps": float(recipe.env.fps),
    }
    torch.manual_seed(seed)
    module = NativePolicyModule(spec)
    module.policy.action_scale.copy_(torch.tensor([15.0, 15.0, 15.0, 15.0, 5.0, 10.0]))
    module.policy.action_shift.copy_(torch.tensor(CENTRE))
    root.mkdir(parents=True, exist_ok=True)
    (root / "config.json").write_text(json.dumps(to_dict(recipe)))
    optimizer = torch.optim.SGD(module.parameters(), lr=0.0)
    save_checkpoint(root / "checkpoints", 0, module, optimizer, None, {"rank0.torch": torch.get_rng_state()},
                    extra={"hparams": module.hparams()})
    return root

