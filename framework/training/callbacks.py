"""Trainer callbacks: ``on_<event>(trainer, module, ...)``; they observe and adjust, never
re-order the loop.

Hook order of ``Trainer.fit`` (the module's own hook of the same name runs just before each
callback hook)::

    fit(module, train_data, val_data, resume):
        join the process group; module.to(device); module.configure_optimizers(trainer.optim)
        if resuming: restore module, optimizer, scheduler, RNG, then callback.load_state_dict(saved)
        on_fit_start
        while step < max_steps and not trainer.should_stop:
            one optimizer step (accumulate micro-batches, clip, step); step += 1
            on_train_batch_end(outputs, step)
            every val_every steps:        validate -> on_validation_end(metrics, step)
            every checkpoint_every steps: callback.state_dict() saved -> on_checkpoint(path, step)
        final checkpoint (when the last step was not one) -> on_checkpoint(path, step)
        on_fit_end

Ranks: hooks run on rank 0 only unless the callback sets ``rank_zero_only = False`` (then on
every rank, e.g. a callback that stops training must stop every rank together). State: what
``state_dict`` returns (JSON-serialisable) is saved in each checkpoint's ``state.json`` under the
callback's ``state_key`` and handed back to ``load_state_dict`` on resume, on every rank.
"""

from __future__ import annotations

import sys
import time
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:
    from barrierflow.training.module import PolicyModule
    from barrierflow.training.trainer import Trainer


class Callback:
    """Base class; override any hook (order: see the module docstring). Set
    ``trainer.should_stop = True`` to stop early.

    Attributes:
        rank_zero_only: True (default): hooks run on rank 0 only, the process that logs and
            writes checkpoints. False: on every rank; the callback must then behave the same on
            every rank (or take part in collectives on all of them).
    """

    rank_zero_only: ClassVar[bool] = True

    @property
    def state_key(self) -> str:
        """The key of this callback's state in a checkpoint (default: its class name)."""
        return type(self).__qualname__

    def state_dict(self) -> dict[str, Any]:
        """JSON-serialisable state to save with each checkpoint (default: none)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned, on resume before ``on_fit_start``."""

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
