"""Training: ``PolicyModule`` (what a step computes) and the ``Trainer`` (when)."""

from barrierflow.training.callbacks import Callback, ProgressBar
from barrierflow.training.module import Batch, OptimSettings, PolicyModule, warmup_cosine
from barrierflow.training.trainer import Trainer

__all__ = [
    "Batch",
    "Callback",
    "OptimSettings",
    "PolicyModule",
    "ProgressBar",
    "Trainer",
    "warmup_cosine",
]
