"""The native policy learns the scripted reach mapping and samples through the Sampler."""

from __future__ import annotations

import torch

from barrierflow.flow import FlowPolicy, Sampler
from barrierflow.policies.native import NativePolicyModule, load_native_policy
from barrierflow.policies.native.config import NativeConfig
from barrierflow.training import Trainer
from barrierflow.training.lerobot_data import CachedDataset, load_datasets, open_metadata


def _batch(data, n):
    items = [data[i] for i in range(0, len(data), max(1, len(data) // n))][:n]
    return torch.utils.data.default_collate(items)


def test_learns_scripted_reach_and_reloads(reach_root, tmp_path):
    meta = open_metadata(reach_root)
    torch.manual_seed(0)
    cfg = NativeConfig(chunk_size=4, d_model=64, n_layers=2, n_heads=4, use_images=False)
    module = NativePolicyModule.from_dataset(cfg, meta)
    module.optim.lr, module.optim.warmup_steps, module.optim.decay_steps = 2e-3, 10, 140
    assert isinstance(module.flow_policy(), FlowPolicy)
    train, val = load_datasets(meta, module.delta_indices(), 0.25)
    train, val = CachedDataset(train), CachedDataset(val)
    trainer = Trainer(max_steps=150, out_dir=tmp_path, batch_size=32, grad_clip=1.0)
    trainer.fit(module, train)
    losses = [h["loss"] for h in trainer.history]
    assert sum(losses[-10:]) / 10 < 0.3 * sum(losses[:10]) / 10
    batch = _batch(val, 40)  # held-out episodes
    metrics = module.validation_step(batch, 0)
    # baseline: hold the current position for the whole chunk
    hold = batch["observation.state"][:, None].expand_as(batch["action"])
    hold_mse = ((hold - batch["action"]) ** 2).mean()
    assert metrics["action_mse"] < 0.5 * hold_mse, (metrics, hold_mse)
    # the checkpoint alone rebuilds the policy: same samples for the same noise
    policy = load_native_policy(tmp_path)
    z0 = torch.randn(len(batch["action"]), 4, 2, generator=torch.Generator().manual_seed(1))
    module.eval()
    a, trace = Sampler(module.policy, steps=10).sample(observation=batch, z0=z0)
    b, _ = Sampler(policy, steps=10).sample(observation=batch, z0=z0)
    torch.testing.assert_close(a, b)
    assert len(trace.steps) == 10


def test_image_only_forward_backward(reach_root):
    meta = open_metadata(reach_root)
    cfg = NativeConfig(
        chunk_size=3,
        d_model=32,
        n_layers=1,
        n_heads=2,
        image_size=16,
        use_environment_state=False,
        cnn_channels=[8, 8],
    )
    module = NativePolicyModule.from_dataset(cfg, meta)
    assert module.policy.image_keys == ["observation.images.front"]
    train, _ = load_datasets(meta, module.delta_indices(), 0.0)
    batch = _batch(train, 4)
    out = module.training_step(batch, 0)
    out["loss"].backward()
    cam = module.policy.cams["observation_images_front"]
    assert cam.net[0].weight.grad.abs().sum() > 0
    # one raw observation (HWC uint8 image, unbatched state) samples a chunk too
    obs = {
        "observation.state": batch["observation.state"][0],
        "task": "reach the target",
        "observation.images.front": (
            batch["observation.images.front"][0].permute(1, 2, 0) * 255
        ).to(torch.uint8),
    }
    chunk, _ = Sampler(module.policy, steps=3).sample(batch_size=2, observation=obs)
    assert chunk.shape == (2, 3, 2)


def test_ema_average_is_what_samples_and_what_reloads(reach_root, tmp_path):
    """ema ← d·ema + (1 − d)·w after each step (d = min(decay, (1+k)/(10+k))); the checkpoint
    restores both, and the reloaded policy is the average, not the last weights."""
    meta = open_metadata(reach_root)
    torch.manual_seed(0)
    cfg = NativeConfig(chunk_size=4, d_model=32, n_layers=1, n_heads=2, use_images=False, ema_decay=0.9)
    module = NativePolicyModule.from_dataset(cfg, meta)
    assert module.flow_policy() is module.ema
    torch.testing.assert_close(module.ema.state_dict(), module.policy.state_dict())  # stats included
    before = {k: v.clone() for k, v in module.ema.named_parameters()}
    with torch.no_grad():
        for p in module.policy.parameters():
            p.add_(torch.randn_like(p))
    module.update_ema(step=100)
    d = min(0.9, 101 / 110)
    for name, p in module.policy.named_parameters():
        torch.testing.assert_close(dict(module.ema.named_parameters())[name], d * before[name] + (1 - d) * p)
    assert module.ema_rate(1) == 2 / 11 and module.ema_rate(10_000) == 0.9

    train, _ = load_datasets(meta, module.delta_indices(), 0.0)
    Trainer(max_steps=5, out_dir=tmp_path, batch_size=8).fit(module, CachedDataset(train))
    assert not torch.equal(module.ema.action_out.weight, module.policy.action_out.weight)
    loaded = load_native_policy(tmp_path)
    torch.testing.assert_close(loaded.action_out.weight, module.ema.action_out.weight)


def test_cached_items_match_lerobots_own_getitem(reach_root):
    """The column-wise cache gives what LeRobot's __getitem__ gives, item by item: chunks
    clamped at episode ends with action_is_pad, images, task, on an episode subset."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    meta = open_metadata(reach_root)
    deltas = {"action": [i / meta.fps for i in range(5)]}
    ds = LeRobotDataset(meta.repo_id, root=meta.root, episodes=[1, 3, 4], delta_timestamps=deltas)
    cached = CachedDataset(ds)
    assert len(cached) == len(ds)
    for i in [0, 1, 17, 18, 19, 20, 39, len(ds) - 1]:
        ours, theirs = cached[i], ds[i]
        assert set(ours) == set(theirs)
        for k, v in theirs.items():
            if isinstance(v, torch.Tensor):
                torch.testing.assert_close(ours[k], v, atol=1 / 255 if "images" in k else 0, rtol=0)
            else:
                assert ours[k] == v, k
    assert cached[19]["action_is_pad"].tolist() == [False, True, True, True, True]


def test_ema_decay_outside_unit_interval_is_rejected():
    import pytest

    from barrierflow.config.base import ConfigError

    for bad in (1.0, -0.1):
        with pytest.raises(ConfigError, match=r"policy\.ema_decay"):
            NativeConfig(ema_decay=bad).validate()
    NativeConfig(ema_decay=0.0).validate()
