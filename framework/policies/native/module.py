"""``NativePolicyModule``: π0's flow-matching loss on the native policy; builds from a
LeRobot dataset's metadata and reloads from a checkpoint (safetensors + state.json)."""

from __future__ import annotations

import copy
import dataclasses
from pathlib import Path
from typing import Any

import torch

from barrierflow.config.policy import policy_config_from_dict
from barrierflow.flow import Sampler
from barrierflow.policies.native.config import NativeConfig
from barrierflow.policies.native.model import ACTION, ENV, STATE, NativePolicy
from barrierflow.training import PolicyModule


def spec_from_dataset(cfg: NativeConfig, meta: Any) -> dict[str, Any]:
    """The JSON spec of a NativePolicy for a LeRobot dataset (``LeRobotDatasetMetadata``)."""
    feats = meta.features
    if ACTION not in feats:
        raise ValueError(f"dataset has no 'action' feature; features: {sorted(feats)}")
    images = [k for k, f in feats.items() if f["dtype"] in ("image", "video")]
    if cfg.image_keys is not None:
        unknown = sorted(set(cfg.image_keys) - set(images))
        if unknown:
            raise ValueError(f"policy.image_keys: {unknown} not in the dataset's images {images}")
        images = list(cfg.image_keys)
    if not cfg.use_images:
        images = []
    env_dim = int(feats[ENV]["shape"][0]) if ENV in feats and cfg.use_environment_state else 0
    state_dim = int(feats[STATE]["shape"][0]) if STATE in feats else 0
    if not (images or state_dim or env_dim):
        raise ValueError("the native policy needs images, observation.state or environment_state")
    channels = {int(feats[k]["shape"][-1]) for k in images} or {3}
    return {
        "policy": dataclasses.asdict(cfg),
        "action_dim": int(feats[ACTION]["shape"][0]),
        "state_dim": state_dim,
        "env_dim": env_dim,
        "image_keys": images,
        "image_channels": channels.pop(),
        "fps": float(meta.fps),
    }


class NativePolicyModule(PolicyModule):
    """Trains :class:`NativePolicy` with π0's loss: τ from a Beta schedule, MSE to
    ``v = x₁ − noise`` at ``x_τ = τ x₁ + (1 − τ) noise``, padded actions masked.

    With ``policy.ema_decay > 0`` an exponential moving average of the weights (``ema``,
    saved in the checkpoint beside ``policy``) is updated after every optimizer step and
    is the policy that samples (validation, evaluation), as in Diffusion Policy and π0."""

    def __init__(self, spec: dict[str, Any]) -> None:
        super().__init__()
        self.policy = NativePolicy(spec)
        a, b = spec["policy"]["time_beta"]
        self.time_beta = (float(a), float(b))
        self.ema_decay = float(spec["policy"].get("ema_decay", 0.0))
        self.ema = copy.deepcopy(self.policy).requires_grad_(False) if self.ema_decay > 0 else None

    @classmethod
    def from_dataset(cls, cfg: NativeConfig, meta: Any) -> NativePolicyModule:
        """Build for ``meta`` (features, stats, fps) and fill the normalisation stats."""
        module = cls(spec_from_dataset(cfg, meta))
        module.policy.set_stats(meta.stats, cfg.normalization)
        if module.ema is not None:
            module.ema.load_state_dict(module.policy.state_dict())
        return module

    def ema_rate(self, step: int) -> float:
        """Decay at optimizer step ``step`` (1-based): ``min(decay, (1 + step) / (10 + step))``,
        so the average forgets the random initialisation quickly early in training."""
        return min(self.ema_decay, (1 + step) / (10 + step))

    @torch.no_grad()
    def update_ema(self, step: int) -> None:
        """``ema ← d·ema + (1 − d)·policy`` for every parameter; buffers are copied."""
        if self.ema is None:
            return
        d = self.ema_rate(step)
        for e, p in zip(self.ema.parameters(), self.policy.parameters(), strict=True):
            e.lerp_(p.detach(), 1.0 - d)
        for e, b in zip(self.ema.buffers(), self.policy.buffers(), strict=True):
            e.copy_(b)

    def on_train_batch_end(self, outputs: dict[str, torch.Tensor], step: int) -> None:
        self.update_ema(step)

    def hparams(self) -> dict[str, Any]:
        return {"native_spec": self.policy.spec}

    def delta_indices(self) -> dict[str, list[int]]:
        return {ACTION: list(range(self.policy.chunk_shape[0]))}

    def flow_policy(self) -> NativePolicy:
        """The sampling policy: the weight average when EMA is on, else the trained weights."""
        return self.ema if self.ema is not None else self.policy

    def sample_time(self, batch_size: int, device: torch.device) -> torch.Tensor:
        """π0's schedule in our convention: LeRobot's t = Beta·0.999 + 0.001, τ = 1 − t."""
        a, b = self.time_beta
        beta = torch.distributions.Beta(torch.tensor(a), torch.tensor(b)).sample((batch_size,))
        return (1.0 - (beta * 0.999 + 0.001)).to(device)

    def training_step(self, batch: dict[str, Any], step: int) -> dict[str, torch.Tensor]:
        cond = self.policy.condition(batch)
        x1 = self.policy.normalize(ACTION, batch[ACTION].float())
        noise = torch.randn_like(x1)
        tau = self.sample_time(x1.shape[0], x1.device)
        t = tau[:, None, None]
        v = self.policy.velocity(t * x1 + (1 - t) * noise, tau, cond)
        err = (v.float() - (x1 - noise)) ** 2
        keep = ~batch.get("action_is_pad", torch.zeros(x1.shape[:2], dtype=torch.bool)).to(
            x1.device
        )
        loss = (err.mean(-1) * keep).sum() / keep.sum().clamp_min(1)
        return {"loss": loss}

    @torch.no_grad()
    def validation_step(self, batch: dict[str, Any], step: int) -> dict[str, torch.Tensor]:
        """Flow loss plus the sampled chunk's error in physical units (``action_mse``)
        and the first action's error (``action0_mae``), through the one Sampler."""
        out = {"loss": self.training_step(batch, step)["loss"]}
        pol = self.flow_policy()
        g = torch.Generator(device=batch[ACTION].device).manual_seed(step)
        chunk, _ = Sampler(pol, steps=pol.num_steps).sample(
            batch_size=batch[ACTION].shape[0],
            observation=batch,
            generator=g,
            device=batch[ACTION].device,
        )
        pred = pol.action_space.to_physical(chunk.double()).float()
        keep = ~batch.get("action_is_pad", torch.zeros(pred.shape[:2], dtype=torch.bool))
        err = ((pred - batch[ACTION].float()) ** 2).mean(-1)
        out["action_mse"] = (err * keep).sum() / keep.sum().clamp_min(1)
        out["action0_mae"] = (pred[:, 0] - batch[ACTION][:, 0].float()).abs().mean()
        return out


def load_native_policy(checkpoint: str | Path) -> NativePolicy:
    """The sampling NativePolicy (EMA weights when trained with them) of a ``barrierflow fit``
    checkpoint (or run directory), in eval mode with gradients off (as the EMA copy always is,
    so both forms run the same kernels). A weights-only checkpoint (``barrierflow export``)
    holds that policy's own ``state_dict`` and loads into it directly."""
    from barrierflow.training import checkpoint as ckpt

    path = ckpt.latest_checkpoint(Path(checkpoint))
    if path is None:
        raise ValueError(f"checkpoint {str(checkpoint)!r}: no checkpoint found")
    state = ckpt.read_state(path)
    spec = state.get("hparams", {}).get("native_spec")
    if spec is None:
        raise ValueError(f"checkpoint {str(path)!r} is not a native policy checkpoint")
    spec = {**spec, "policy": dataclasses.asdict(policy_config_from_dict(spec["policy"]))}
    if state.get("weights_only"):
        policy = NativePolicy(spec)
        ckpt.load_model(path, policy)
        return policy.requires_grad_(False).eval()
    module = NativePolicyModule(spec)
    ckpt.load_model(path, module)
    return module.flow_policy().requires_grad_(False).eval()


def sampling_weights(checkpoint: str | Path) -> dict[str, torch.Tensor]:
    """What a weights-only checkpoint keeps (the registry's ``export``): the ``state_dict`` of
    the policy that samples, the EMA average when the run kept one, else the trained weights."""
    return {k: v.detach().contiguous().clone() for k, v in load_native_policy(checkpoint).state_dict().items()}


def load_flow_policy(config: NativeConfig, checkpoint: str | Path, pretrained: str | Path | None = None) -> Any:
    """The registry's loader (:class:`~barrierflow.config.policy.PolicyType`): the run's own checkpoint."""
    if pretrained is not None:
        raise ValueError(
            f"--lerobot-dir {str(pretrained)!r}: policy.type='native' loads its run's own checkpoint; a saved LeRobot "
            "policy directory is for policy types pi0, pi05 and smolvla"
        )
    return load_native_policy(checkpoint)
