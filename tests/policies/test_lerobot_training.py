"""Fine-tuning a tiny π0 through our PolicyModule interface on a LeRobotDataset made here."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from barrierflow.policies.lerobot.config import LeRobotConfig
from barrierflow.policies.lerobot.module import LeRobotPolicyModule, build_policy_module
from barrierflow.training import PolicyModule

FPS, CHUNK = 10, 4


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Two 12-frame episodes: the action is a smooth function of the state."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        "observation.state": {"dtype": "float32", "shape": (4,), "names": None},
        "observation.images.cam": {
            "dtype": "image",
            "shape": (32, 32, 3),
            "names": ["height", "width", "channels"],
        },
        "action": {"dtype": "float32", "shape": (3,), "names": None},
    }
    root = tmp_path_factory.mktemp("ds") / "tiny"
    ds = LeRobotDataset.create(
        "local/tiny", fps=FPS, features=features, root=root, use_videos=False
    )
    rng = np.random.default_rng(0)
    for _ in range(2):
        for t in range(12):
            state = np.array([np.sin(t / 3), np.cos(t / 3), t / 12, 1.0], dtype=np.float32)
            ds.add_frame(
                {
                    "observation.state": state,
                    "observation.images.cam": rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                    "action": (state[:3] * np.array([30, 60, 100])).astype(np.float32),
                    "task": "follow the curve",
                }
            )
        ds.save_episode()
    ds.finalize()
    return LeRobotDataset("local/tiny", root=root)


def _batch(dataset, module):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    deltas = {k: [i / FPS for i in v] for k, v in module.delta_indices().items()}
    chunked = LeRobotDataset("local/tiny", root=dataset.root, delta_timestamps=deltas)
    return next(iter(torch.utils.data.DataLoader(chunked, batch_size=6, shuffle=False)))


def test_few_steps_reduce_the_loss(dataset):
    config = LeRobotConfig(type="pi0", chunk_size=CHUNK, num_steps=5, overrides={"tiny": True})
    module = build_policy_module(config, dataset.meta)
    assert isinstance(module, PolicyModule) and isinstance(module, LeRobotPolicyModule)
    assert module.delta_indices() == {"action": list(range(CHUNK))}
    batch = _batch(dataset, module)
    module.optim.lr = 3e-3
    optimizer, scheduler = module.configure_optimizers()

    def loss_at_fixed_noise() -> float:
        with torch.random.fork_rng(), torch.no_grad():
            torch.manual_seed(0)
            return float(module.training_step(batch, 0)["loss"])

    before = loss_at_fixed_noise()
    module.train()
    for step in range(25):
        loss = module.training_step(batch, step)["loss"]
        assert loss.ndim == 0 and loss.requires_grad
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        scheduler.step()
    after = loss_at_fixed_noise()
    assert after < 0.75 * before, (before, after)

    # the trained module samples through the Sampler in the dataset's physical units
    flow = module.flow_policy()
    obs = {k: v[:2] for k, v in batch.items() if k.startswith("observation.")}
    obs["task"] = batch["task"][:2]
    chunk, _ = flow.sample(obs, generator=torch.Generator().manual_seed(0))
    assert chunk.shape == (2, CHUNK, 3)
    stats = dataset.meta.stats["action"]
    torch.testing.assert_close(
        flow.action_space.shift.float(), torch.as_tensor(stats["mean"]).float()
    )


@pytest.mark.parametrize("kind", ["pi0", "pi05", "smolvla"])
def test_module_steps_exports_and_reloads(kind, dataset, tmp_path):
    import json

    from barrierflow.policies import from_lerobot

    config = LeRobotConfig(type=kind, chunk_size=CHUNK, num_steps=3, overrides={"tiny": True})
    module = build_policy_module(config, dataset.meta)
    batch = _batch(dataset, module)
    loss = module.training_step(batch, 0)["loss"]
    loss.backward()
    assert torch.isfinite(loss)
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.parameters())
    json.dumps(module.hparams())  # checkpoints store it as JSON

    reloaded = from_lerobot(str(module.save_pretrained(tmp_path / kind)))
    obs = {k: v[:1] for k, v in batch.items() if k.startswith("observation.")}
    obs["task"] = batch["task"][:1]
    noise = torch.randn(1, *reloaded.chunk_shape, generator=torch.Generator().manual_seed(4))
    ours, _ = reloaded.sample(obs, noise=noise.clone())
    original, _ = module.flow_policy().sample(obs, noise=noise.clone())
    assert ours.shape == (1, CHUNK, 3)
    torch.testing.assert_close(ours, original, atol=0, rtol=0)


def test_a_tiny_backbone_folder_goes_with_its_module(dataset):
    import gc
    from pathlib import Path

    config = LeRobotConfig(type="smolvla", chunk_size=CHUNK, num_steps=3, overrides={"tiny": True})
    module = build_policy_module(config, dataset.meta)
    backbone = Path(module.policy.config.vlm_model_name)
    assert (backbone / "config.json").is_file()  # saving copies it from there
    del module
    gc.collect()
    assert not backbone.exists()
