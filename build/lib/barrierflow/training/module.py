"""``PolicyModule``: what a training step computes (Lightning style); the Trainer owns when."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

if TYPE_CHECKING:
    from barrierflow.flow import FlowPolicy
    from barrierflow.training.trainer import Trainer

Batch = dict[str, Any]


@dataclass
class OptimSettings:
    """Hyper-parameters of the default AdamW + warmup/cosine schedule. A module's own
    (``module.optim``) are its defaults; ``fit`` passes the recipe's through the Trainer."""

    lr: float = 1e-4
    weight_decay: float = 0.0
    betas: tuple[float, float] = (0.9, 0.95)
    eps: float = 1e-8
    warmup_steps: int = 0
    decay_steps: int = 0  # 0: constant after warmup; else cosine to ``min_lr_ratio * lr``
    min_lr_ratio: float = 0.1


def warmup_cosine(settings: OptimSettings) -> Any:
    """LR multiplier ``f(step)``: linear warmup, then cosine decay (or constant)."""

    def f(step: int) -> float:
        if settings.warmup_steps and step < settings.warmup_steps:
            return (step + 1) / settings.warmup_steps
        if not settings.decay_steps:
            return 1.0
        t = min(1.0, (step - settings.warmup_steps) / max(1, settings.decay_steps))
        cosine = 0.5 * (1 + math.cos(math.pi * t))
        return settings.min_lr_ratio + (1 - settings.min_lr_ratio) * cosine

    return f


class PolicyModule(nn.Module):
    """Base class of trainable policies: subclass and implement :meth:`training_step`.

    Interface (stable): ``training_step(batch, step) -> {"loss": tensor, ...}``,
    ``validation_step(batch, step) -> {name: tensor}``,
    ``configure_optimizers(settings) -> (optimizer, scheduler | None)``, hooks ``on_*``,
    ``delta_indices()`` (frame offsets the dataset must load, e.g. an action chunk),
    ``flow_policy()`` (a :class:`barrierflow.flow.FlowPolicy` for the Sampler) and
    ``hparams()`` (JSON saved with checkpoints). Parameters and buffers are saved through
    the ordinary ``nn.Module.state_dict``.
    """

    def __init__(self) -> None:
        super().__init__()
        self.optim = OptimSettings()
        self.trainer: Trainer | None = None

    # --- what a step computes -------------------------------------------------------------
    def training_step(self, batch: Batch, step: int) -> dict[str, torch.Tensor]:
        """Loss on one (micro-)batch; the dict must hold a scalar ``"loss"``."""
        raise NotImplementedError(f"{type(self).__name__}.training_step is not implemented")

    def validation_step(self, batch: Batch, step: int) -> dict[str, torch.Tensor]:
        """Metrics on one validation batch (default: the training loss under no_grad)."""
        return {k: v.detach() for k, v in self.training_step(batch, step).items()}

    def configure_optimizers(self, settings: OptimSettings | None = None) -> tuple[torch.optim.Optimizer, Any]:
        """AdamW and a warmup/cosine ``LambdaLR`` with ``settings`` (default: ``self.optim``).

        Args:
            settings: the run's optimiser settings (the Trainer's ``optim``), or None for the
                module's own defaults.

        Returns:
            ``(optimizer, scheduler)``; the scheduler is stepped once per optimizer step.
        """
        s = settings or self.optim
        params = [p for p in self.parameters() if p.requires_grad]
        opt = torch.optim.AdamW(
            params, lr=s.lr, betas=tuple(s.betas), eps=s.eps, weight_decay=s.weight_decay
        )
        return opt, torch.optim.lr_scheduler.LambdaLR(opt, warmup_cosine(s))

    # --- data and inference ---------------------------------------------------------------
    def delta_indices(self) -> dict[str, list[int]]:
        """Frame offsets per dataset feature (``{"action": [0, …, H-1]}`` for chunks)."""
        return {}

    def transfer_batch(self, batch: Batch, device: torch.device) -> Batch:
        """Move the tensors of a collated batch to ``device``."""
        return {
            k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v
            for k, v in batch.items()
        }

    def flow_policy(self) -> FlowPolicy:
        """The policy the one :class:`barrierflow.flow.Sampler` samples."""
        raise NotImplementedError(f"{type(self).__name__}.flow_policy is not implemented")

    def hparams(self) -> dict[str, Any]:
        """JSON-serialisable settings needed to rebuild this module from a checkpoint."""
        return {}

    # --- hooks (called by the Trainer; override as needed) -------------------------------
    def on_fit_start(self) -> None:
        """Before the first step (after a resume has restored state)."""

    def on_fit_end(self) -> None:
        """After the last step."""

    def on_train_batch_end(self, outputs: dict[str, torch.Tensor], step: int) -> None:
        """After each optimizer step, with that step's (averaged) outputs."""

    def on_validation_end(self, metrics: dict[str, float], step: int) -> None:
        """After a validation pass, with its averaged metrics."""
