"""Tiny modules and datasets for trainer tests."""

from __future__ import annotations

import torch
from torch import nn

from barrierflow.training import PolicyModule


class DictData(torch.utils.data.Dataset):
    """y = x @ W + noise-free target; items are dicts like a LeRobotDataset's."""

    def __init__(self, n: int = 64, seed: int = 0) -> None:
        g = torch.Generator().manual_seed(seed)
        self.x = torch.randn(n, 4, generator=g)
        self.y = self.x @ torch.randn(4, 3, generator=g)

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i: int) -> dict:
        return {"x": self.x[i], "y": self.y[i], "task": "t"}


class Regressor(PolicyModule):
    """MLP regression; ``noisy`` adds global-RNG noise to the loss (tests RNG resume)."""

    def __init__(self, noisy: bool = True, dropout: float = 0.0) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(4, 16), nn.Tanh(), nn.Dropout(dropout), nn.Linear(16, 3))
        self.noisy = noisy
        self.optim.lr = 1e-2
        self.optim.warmup_steps = 3
        self.optim.decay_steps = 20

    def training_step(self, batch: dict, step: int) -> dict[str, torch.Tensor]:
        pred = self.net(batch["x"])
        target = batch["y"]
        if self.noisy:
            target = target + 0.1 * torch.randn_like(target)
        return {"loss": ((pred - target) ** 2).mean()}
