"""Trainer callbacks: ``on_<event>(trainer, module, ...)``; they observe and adjust, never
re-order the loop."""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from barrierflow.training.module import PolicyModule
    from barrierflow.training.trainer import Trainer


class Callback:
    """Base class; override any hook. Set ``trainer.should_stop = True`` to stop early."""

    def on_fit_start(self, trainer: Trainer, module: PolicyModule) -> None:
        """After setup and resume, before the first step."""

    def on_train_batch_end(
        self, trainer: Trainer, module: PolicyModule, outputs: dict[str, float], step: int
    ) -> None:
        """After optimizer step ``step`` (1-based), with its averaged outputs."""

    def on_validation_end(
        self, trainer: Trainer, module: PolicyModule, metrics: dict[str, float], step: int
    ) -> None:
        """After a validation pass."""

    def on_checkpoint(self, trainer: Trainer, module: PolicyModule, path: Any, step: int) -> None:
        """After a checkpoint directory was written (rank 0)."""

    def on_fit_end(self, trainer: Trainer, module: PolicyModule) -> None:
        """After the last step (also after an early stop)."""


class ProgressBar(Callback):
    """One console line: step/total, loss, steps/s and ETA (rank 0 only)."""

    def __init__(self, every: int = 1, stream: Any = None) -> None:
        self.every = every
        self.stream = stream or sys.stderr
        self._t0 = 0.0
        self._s0 = 0
        self._loss: float | None = None

    def on_fit_start(self, trainer: Trainer, module: PolicyModule) -> None:
        self._t0, self._s0 = time.perf_counter(), trainer.step

    def on_train_batch_end(
        self, trainer: Trainer, module: PolicyModule, outputs: dict[str, float], step: int
    ) -> None:
        loss = outputs.get("loss")
        if loss is not None:
            self._loss = loss if self._loss is None else 0.9 * self._loss + 0.1 * loss
        if step % self.every and step != trainer.max_steps:
            return
        elapsed = max(time.perf_counter() - self._t0, 1e-9)
        rate = (step - self._s0) / elapsed
        eta = (trainer.max_steps - step) / rate if rate > 0 else float("inf")
        tty = getattr(self.stream, "isatty", lambda: False)()
        line = (
            f"step {step}/{trainer.max_steps}  loss {self._loss:.4f}  "
            f"{rate:.2f} steps/s  ETA {_fmt(eta)}"
        )
        self.stream.write(("\r" + line + "\x1b[K") if tty else line + "\n")
        self.stream.flush()

    def on_validation_end(
        self, trainer: Trainer, module: PolicyModule, metrics: dict[str, float], step: int
    ) -> None:
        text = "  ".join(f"{k} {v:.4f}" for k, v in metrics.items())
        self.stream.write(f"\nvalidation @ {step}: {text}\n")

    def on_fit_end(self, trainer: Trainer, module: PolicyModule) -> None:
        self.stream.write("\n")
        self.stream.flush()


def _fmt(seconds: float) -> str:
    if seconds == float("inf"):
        return "?"
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"
