"""Training: ``PolicyModule`` (what a step computes) and the ``Trainer`` (when)."""

from barrierflow.training.module import Batch, OptimSettings, PolicyModule, warmup_cosine

__all__ = ["Batch", "OptimSettings", "PolicyModule", "warmup_cosine"]
