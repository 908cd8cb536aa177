"""Temporal U-Net over a plan (B, H, n): 1-D convolutions along the horizon, as in Diffuser,
with the flow time τ and the (start, goal) condition added to every residual block."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import torch
from torch import nn


def time_embedding(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Sinusoidal features of τ ∈ [0, 1] (B,) → (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(1000.0) * torch.arange(half, device=tau.device, dtype=tau.dtype) / half)
    angles = 100.0 * tau[:, None] * freqs[None]
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


class ResidualBlock(nn.Module):
    """Two conv–GroupNorm–Mish layers; the embedding shifts the first one's output."""

    def __init__(self, c_in: int, c_out: int, emb_dim: int, kernel: int = 5) -> None:
        super().__init__()
        groups = 8 if c_out % 8 == 0 else 1
        self.conv1 = nn.Sequential(
            nn.Conv1d(c_in, c_out, kernel, padding=kernel // 2), nn.GroupNorm(groups, c_out), nn.Mish()
        )
        self.conv2 = nn.Sequential(
            nn.Conv1d(c_out, c_out, kernel, padding=kernel // 2), nn.GroupNorm(groups, c_out), nn.Mish()
        )
        self.emb = nn.Linear(emb_dim, c_out)
        self.skip = nn.Conv1d(c_in, c_out, 1) if c_in != c_out else nn.Identity()

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        h = self.conv1(x) + self.emb(emb)[:, :, None]
        return self.conv2(h) + self.skip(x)


class TemporalUNet(nn.Module):
    """v(z, τ, c): plans (B, H, n), times (B,), conditions (B, cond_dim) → velocities (B, H, n).

    ``fold`` consecutive waypoints are stacked into one input column first (a plan of 384
    smooth waypoints is 48 columns of 8), which makes a step ~fold× cheaper on a CPU. H must
    be divisible by fold · 2^(len(channels) − 1).
    """

    def __init__(
        self, dim: int = 2, cond_dim: int = 4, channels: Sequence[int] = (32, 64, 128), emb_dim: int = 64, fold: int = 8
    ):
        super().__init__()
        self.dim, self.cond_dim, self.channels, self.fold = dim, cond_dim, tuple(channels), fold
        self.emb_dim = emb_dim
        dim = dim * fold
        self.embed = nn.Sequential(
            nn.Linear(emb_dim + cond_dim, emb_dim * 2), nn.Mish(), nn.Linear(emb_dim * 2, emb_dim)
        )
        widths = [dim, *channels]
        self.down = nn.ModuleList()
        for i, (a, b) in enumerate(itertools.pairwise(widths)):
            last = i == len(channels) - 1
            self.down.append(
                nn.ModuleList(
                    [ResidualBlock(a, b, emb_dim), ResidualBlock(b, b, emb_dim),
                     nn.Identity() if last else nn.Conv1d(b, b, 3, stride=2, padding=1)]
                )
            )
        mid = channels[-1]
        self.mid = nn.ModuleList([ResidualBlock(mid, mid, emb_dim), ResidualBlock(mid, mid, emb_dim)])
        self.up = nn.ModuleList()
        rev = list(reversed(channels))
        for a, b in itertools.pairwise(rev):
            self.up.append(
                nn.ModuleList(
                    [ResidualBlock(a * 2, b, emb_dim), ResidualBlock(b, b, emb_dim),
                     nn.ConvTranspose1d(b, b, 4, stride=2, padding=1)]
                )
            )
        self.out = nn.Sequential(
            nn.Conv1d(channels[0], channels[0], 5, padding=2), nn.Mish(), nn.Conv1d(channels[0], dim, 1)
        )

    @property
    def stride(self) -> int:
        return self.fold * 2 ** (len(self.channels) - 1)

    def forward(self, z: torch.Tensor, tau: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        if z.shape[1] % self.stride:
            raise ValueError(f"TemporalUNet: horizon {z.shape[1]} must be divisible by {self.stride}")
        emb = self.embed(torch.cat([time_embedding(tau.to(z.dtype), self.emb_dim), cond.to(z.dtype)], -1))
        B, H, n = z.shape
        x = z.reshape(B, H // self.fold, self.fold * n).transpose(1, 2)
        skips = []
        for block1, block2, down in self.down:
            x = block2(block1(x, emb), emb)
            skips.append(x)
            x = down(x)
        for block in self.mid:
            x = block(x, emb)
        for block1, block2, up in self.up:
            x = torch.cat([x, skips.pop()], dim=1)
            x = up(block2(block1(x, emb), emb))
        return self.out(x).transpose(1, 2).reshape(B, H, n)
