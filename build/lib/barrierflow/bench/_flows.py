"""Velocity networks shared by the sampler/safety benchmarks (the synthetic flows are
:mod:`barrierflow.flow.synthetic`)."""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import nn


def time_embedding(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal embedding (B, dim) of flow times τ (B,)."""
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, dtype=tau.dtype, device=tau.device) / half)
    ang = tau.unsqueeze(1) * freqs.unsqueeze(0) * 2 * math.pi
    return torch.cat([ang.sin(), ang.cos()], dim=1)


class TinyVelocityMLP(nn.Module):
    """Small per-waypoint MLP velocity v(z, τ) (a random-weight policy when untrained)."""

    def __init__(self, n: int, width: int = 64, seed: int = 0) -> None:
        super().__init__()
        gen_state = torch.random.get_rng_state()
        torch.manual_seed(seed)
        self.width = width
        self.net = nn.Sequential(nn.Linear(n + width, width), nn.GELU(), nn.Linear(width, width), nn.GELU(),
                                 nn.Linear(width, n))
        torch.random.set_rng_state(gen_state)

    @torch.inference_mode()
    def forward(self, z: torch.Tensor, tau: torch.Tensor, condition: Any = None) -> torch.Tensor:
        """Velocity (B, H, n) at ``z`` (B, H, n) and ``tau`` (B,)."""
        emb = time_embedding(tau.to(z.dtype), self.width).unsqueeze(1).expand(-1, z.shape[1], -1)
        return self.net(torch.cat([z, emb], dim=-1).to(self.net[0].weight.dtype)).to(z.dtype)


class ActionExpertTransformer(nn.Module):
    """Velocity transformer over the H action tokens, sized like (a slice of) π0's action expert."""

    def __init__(self, n: int, horizon: int, width: int = 1024, layers: int = 4, heads: int = 16,
                 ff: int = 4096, seed: int = 0) -> None:
        super().__init__()
        gen_state = torch.random.get_rng_state()
        torch.manual_seed(seed)
        self.width = width
        self.inp = nn.Linear(n, width)
        self.pos = nn.Parameter(0.02 * torch.randn(horizon, width))
        self.time = nn.Linear(width, width)
        layer = nn.TransformerEncoderLayer(width, heads, ff, dropout=0.0, batch_first=True, norm_first=True)
        self.body = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        self.out = nn.Linear(width, n)
        torch.random.set_rng_state(gen_state)
        self.eval()

    @torch.inference_mode()
    def forward(self, z: torch.Tensor, tau: torch.Tensor, condition: Any = None) -> torch.Tensor:
        """Velocity (B, H, n) at ``z`` (B, H, n) and ``tau`` (B,)."""
        x = self.inp(z.float()) + self.pos + self.time(time_embedding(tau.float(), self.width)).unsqueeze(1)
        return self.out(self.body(x)).to(z.dtype)


def num_params(module: nn.Module) -> int:
    """Number of parameters of ``module``."""
    return sum(p.numel() for p in module.parameters())
