"""The planner's training module (rectified flow with inpainted endpoints) and its FlowPolicy.

Plans live in MIN_MAX-normalised space ([-1, 1] per axis over the training positions, the
peers' normalisation); the first and last waypoints are pinned to the start and the goal
(Diffuser's inpainting) and the network also sees them as its condition. Checkpoints are
``model.safetensors`` + ``planner.json`` (architecture, normalisation, validated settings).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from barrierflow.flow import ActionSpace
from barrierflow.policies.planner.model import TemporalUNet
from barrierflow.training.module import PolicyModule

CONFIG_FILE, WEIGHTS_FILE = "planner.json", "model.safetensors"
MIN_ONE_MINUS_TAU = 1e-3


class PlannerPolicy:
    """FlowPolicy of a trained planner: ``condition({"start": (B, 2), "goal": (B, 2)})``
    (physical units) → ``{"cond", "pinned"}``; sample with an :class:`~barrierflow.flow.inpaint.Inpaint`
    callback on waypoints (0, H − 1) last in the list."""

    def __init__(self, net: TemporalUNet, horizon: int, action_space: ActionSpace, info: dict[str, Any]) -> None:
        self.net = net.eval()
        self.chunk_shape = (horizon, net.dim)
        self.action_space = action_space
        self.info = info

    def condition(self, observation: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        start = torch.as_tensor(observation["start"], dtype=torch.float32).reshape(-1, 2)
        goal = torch.as_tensor(observation["goal"], dtype=torch.float32).reshape(-1, 2)
        pinned = self.action_space.from_physical(torch.stack([start, goal], 1)).float()
        return {"cond": pinned.flatten(1), "pinned": pinned}

    @torch.no_grad()
    def velocity(self, z: torch.Tensor, tau: torch.Tensor, condition: dict[str, torch.Tensor]) -> torch.Tensor:
        """v = (x̂ − z)/(1 − τ): the rectified flow's velocity from the predicted clean plan x̂."""
        return plan_velocity(self.net(z.float(), tau.float(), condition["cond"]).to(z.dtype), z, tau)


def plan_velocity(x_hat: torch.Tensor, z: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """Rectified flow z_τ = (1 − τ)ε + τx has velocity x − ε = (x − z_τ)/(1 − τ)."""
    return (x_hat - z) / (1 - tau.to(z.dtype)).clamp_min(MIN_ONE_MINUS_TAU).view(-1, 1, 1)


class PlannerModule(PolicyModule):
    """Rectified flow z_τ = (1 − τ)ε + τx, τ ~ U(0, 1), with the network predicting the clean
    plan x̂ (loss ‖x̂ − x‖²; the velocity is (x̂ − z)/(1 − τ)): a smooth x̂ is far easier for a
    small net to learn on a CPU budget than the noise-carrying x − ε. z_τ's endpoints are set to
    the plan's own (as at sampling) and left out of the loss."""

    def __init__(
        self, horizon: int, low: list[float], high: list[float], channels: list[int] | None = None, fold: int = 8
    ) -> None:
        super().__init__()
        self.horizon, self.low, self.high = int(horizon), list(low), list(high)
        self.channels, self.fold = list(channels or [32, 64, 128]), int(fold)
        self.net = TemporalUNet(dim=2, cond_dim=4, channels=self.channels, fold=self.fold)
        if self.horizon % self.net.stride:
            raise ValueError(f"policy.chunk_size={horizon}: the planner needs a multiple of {self.net.stride}")
        self.space = ActionSpace.from_stats("MIN_MAX", {"min": low, "max": high})

    def hparams(self) -> dict[str, Any]:
        return {"horizon": self.horizon, "low": self.low, "high": self.high, "channels": self.channels,
                "fold": self.fold}

    def training_step(self, batch: dict[str, Any], step: int) -> dict[str, torch.Tensor]:
        x = self.space.from_physical(batch["plan"]).float()
        eps = torch.randn_like(x)
        tau = torch.rand(x.shape[0], device=x.device)
        z = (1 - tau[:, None, None]) * eps + tau[:, None, None] * x
        z[:, [0, -1]] = x[:, [0, -1]]
        x_hat = self.net(z, tau, x[:, [0, -1]].flatten(1))
        loss = (x_hat - x)[:, 1:-1].square().mean()
        return {"loss": loss}

    def flow_policy(self) -> PlannerPolicy:
        return PlannerPolicy(self.net, self.horizon, self.space, self.hparams())


def save_planner(module: PlannerModule, out: str | Path, extra: dict[str, Any]) -> Path:
    """Write ``out/model.safetensors`` and ``out/planner.json`` atomically."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().cpu().contiguous() for k, v in module.net.state_dict().items()}
    tmp = out / f".{WEIGHTS_FILE}.tmp"
    save_file(tensors, str(tmp))
    os.replace(tmp, out / WEIGHTS_FILE)
    tmp = out / f".{CONFIG_FILE}.tmp"
    tmp.write_text(json.dumps({**module.hparams(), **extra}, indent=1))
    os.replace(tmp, out / CONFIG_FILE)
    return out


def load_planner(path: str | Path) -> PlannerPolicy:
    """A planner from a directory with ``planner.json`` + ``model.safetensors``, or from a
    ``barrierflow fit`` run directory (its newest checkpoint); weights are checked key by key."""
    path = Path(path)
    if not (path / CONFIG_FILE).is_file():
        raise ValueError(f"planner {str(path)!r}: no {CONFIG_FILE} (expected checkpoints/maze2d or a fit run dir)")
    info = json.loads((path / CONFIG_FILE).read_text())
    for key in ("horizon", "low", "high", "channels", "fold"):
        if key not in info:
            raise ValueError(f"planner {str(path / CONFIG_FILE)!r}: missing {key!r}")
    weights = path / WEIGHTS_FILE
    if not weights.is_file():
        raise ValueError(f"planner {str(path)!r}: no {WEIGHTS_FILE}")
    module = PlannerModule(info["horizon"], info["low"], info["high"], info["channels"], info["fold"])
    try:
        missing, unexpected = module.net.load_state_dict(load_file(str(weights)), strict=False)
    except RuntimeError as err:  # a tensor of the wrong shape
        raise ValueError(f"planner {str(weights)!r}: weights do not fit {CONFIG_FILE}'s architecture: {err}") from err
    if missing or unexpected:
        raise ValueError(f"planner {str(weights)!r}: missing keys {missing[:5]}, unexpected keys {unexpected[:5]}")
    policy = module.flow_policy()
    policy.info = info
    return policy


def load_flow_policy(config: Any, checkpoint: str | Path, pretrained: str | Path | None = None) -> PlannerPolicy:
    """The registry's loader (:class:`~barrierflow.config.policy.PolicyType`): :func:`load_planner`
    of ``checkpoint``."""
    return load_planner(checkpoint)
