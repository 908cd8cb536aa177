"""The ``train`` section of a recipe: how ``barrierflow fit`` trains (the ``policy`` section,
what it trains, is :mod:`barrierflow.config.policy`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from barrierflow.config.base import ConfigError


@dataclass
class TrainConfig:
    """How ``barrierflow fit`` trains: data, optimiser, cadence, precision and devices.

    ``dataset`` is a LeRobotDataset root directory (default: the recipe's
    ``dataset.out``/``dataset.root``); ``repo_id`` its id (default: the directory name).
    ``steps`` counts optimizer steps; one step sees ``batch_size * accumulate * devices``
    samples. ``val_fraction`` of the episodes (at least one when > 0) is held out.
    ``cache: true`` decodes the dataset once into memory (images as uint8; memory grows with the
    frames); ``cache: false`` streams it (:class:`barrierflow.training.streaming.
    StreamedDataset`: images decoded per item, ``stream_cache_mb`` of encoded row groups and
    ``stream_decoded_mb`` of decoded frames kept per worker), so memory stays flat in the number of
    frames; with ``prefetch`` and no workers a background thread fetches the next streamed batches
    while the step runs. ``auto`` (the default) streams datasets with image features and caches the
    others (numeric columns: a few dozen bytes a frame).
    """

    dataset: str | None = None
    repo_id: str | None = None
    steps: int = 3000
    batch_size: int = 32
    accumulate: int = 1
    lr: float = 3e-4
    weight_decay: float = 1e-4
    warmup_steps: int = 100
    cosine_decay: bool = True
    grad_clip: float | None = 1.0
    precision: Literal["fp32", "bf16"] = "fp32"
    seed: int = 0
    devices: int = 1
    num_workers: int = 0
    cache: bool | Literal["auto"] = "auto"
    stream_cache_mb: float = 256.0
    stream_decoded_mb: float = 1024.0
    prefetch: bool = True
    val_fraction: float = 0.1
    val_every: int = 250
    val_batches: int = 8
    checkpoint_every: int = 500
    keep_checkpoints: int = 2
    log_every: int = 10
    progress: bool = True

    def validate(self) -> None:
        """Raise a ConfigError naming the first invalid field."""
        positive = ("steps", "batch_size", "accumulate", "devices", "keep_checkpoints", "log_every")
        for name in positive:
            if getattr(self, name) < 1:
                raise ConfigError(f"train.{name}={getattr(self, name)}: must be >= 1")
        for name in ("warmup_steps", "num_workers", "val_every", "val_batches", "checkpoint_every"):
            if getattr(self, name) < 0:
                raise ConfigError(f"train.{name}={getattr(self, name)}: must be >= 0 (0 disables)")
        if self.lr <= 0:
            raise ConfigError(f"train.lr={self.lr}: must be > 0")
        for name in ("stream_cache_mb", "stream_decoded_mb"):
            if not getattr(self, name) >= 0:  # NaN too
                raise ConfigError(f"train.{name}={getattr(self, name)}: must be >= 0")
        if not 0 <= self.val_fraction < 1:
            raise ConfigError(f"train.val_fraction={self.val_fraction}: must be in [0, 1)")
        if self.grad_clip is not None and self.grad_clip <= 0:
            raise ConfigError(f"train.grad_clip={self.grad_clip}: must be > 0 or null (no clip)")
