"""The ``Trainer``: the loop, devices, precision, accumulation, clipping, validation and
checkpoint cadence, callbacks and the logger. The module owns what a step computes."""

from __future__ import annotations

import contextlib
import itertools
import time
from pathlib import Path
from typing import Any, Literal

import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader, Dataset

from barrierflow.training import checkpoint as ckpt
from barrierflow.training import distributed
from barrierflow.training.callbacks import Callback
from barrierflow.training.data import ResumableBatchSampler, prefetched
from barrierflow.training.module import OptimSettings, PolicyModule
from barrierflow.training.serialize import rng_state, seed_everything, set_rng_state


class _TrainingStep(nn.Module):
    """Routes ``forward`` to ``module.training_step`` so DDP's gradient hooks fire."""

    def __init__(self, module: PolicyModule) -> None:
        super().__init__()
        self.module = module

    def forward(self, batch: dict[str, Any], step: int) -> dict[str, torch.Tensor]:
        return self.module.training_step(batch, step)


class Trainer:
    """Optimizer-step loop for a :class:`PolicyModule` over a map-style dataset.

    ``max_steps`` counts optimizer steps; each sees ``accumulate`` micro-batches of
    ``batch_size`` per process. ``precision="bf16"`` runs steps under autocast.
    ``checkpoint_every``/``val_every`` are step cadences (0 disables); a checkpoint is
    also written at the end. With ``WORLD_SIZE > 1`` in the environment (torchrun or
    :func:`barrierflow.training.distributed.spawn`) the module is wrapped in DDP. ``optim``
    (the run's optimiser settings) is passed to ``module.configure_optimizers``; None keeps the
    module's own ``module.optim``. ``prefetch`` fetches training batches ahead in a background
    thread (:func:`~barrierflow.training.data.prefetched`; for datasets whose items draw no random numbers).
    """

    def __init__(
        self,
        max_steps: int,
        out_dir: str | Path | None = None,
        batch_size: int = 32,
        accumulate: int = 1,
        precision: Literal["fp32", "bf16"] = "fp32",
        grad_clip: float | None = None,
        val_every: int = 0,
        val_batches: int = 8,
        checkpoint_every: int = 0,
        keep_checkpoints: int = 2,
        callbacks: list[Callback] | tuple[Callback, ...] = (),
        logger: Any = None,
        log_every: int = 10,
        seed: int = 0,
        num_workers: int = 0,
        prefetch: bool = False,
        device: str | torch.device | None = None,
        optim: OptimSettings | None = None,
    ) -> None:
        if precision not in ("fp32", "bf16"):
            raise ValueError(f"precision={precision!r}: expected 'fp32' or 'bf16'")
        if max_steps < 1 or batch_size < 1 or accumulate < 1:
            raise ValueError(
                f"max_steps={max_steps}, batch_size={batch_size}, accumulate={accumulate}: "
                "all must be >= 1"
            )
        self.max_steps, self.batch_size, self.accumulate = max_steps, batch_size, accumulate
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.precision, self.grad_clip = precision, grad_clip
        self.val_every, self.val_batches = val_every, val_batches
        self.checkpoint_every, self.keep_checkpoints = checkpoint_every, keep_checkpoints
        self.callbacks = list(callbacks)
        self.logger, self.log_every = logger, log_every
        self.seed, self.num_workers, self.prefetch = seed, num_workers, prefetch
        self.optim = optim
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.step = 0
        self.should_stop = False
        self.history: list[dict[str, float]] = []
        self.val_history: list[dict[str, float]] = []
        self.rank, self.world = 0, 1

    @property
    def is_main(self) -> bool:
        """True on rank 0 (the process that writes checkpoints and logs)."""
        return self.rank == 0

    @property
    def checkpoint_root(self) -> Path | None:
        """``out_dir/checkpoints`` (None without an output directory)."""
        return self.out_dir / "checkpoints" if self.out_dir is not None else None

    # ------------------------------------------------------------------------------------
    def fit(
        self,
        module: PolicyModule,
        train_data: Dataset,
        val_data: Dataset | None = None,
        resume: bool | str | Path = False,
    ) -> dict[str, Any]:
        """Train until ``max_steps`` (or ``should_stop``); hook order: :mod:`barrierflow.training.callbacks`.

        Args:
            module: what a step computes; moved to the Trainer's device.
            train_data: a map-style dataset of dict items (collated into batches of ``batch_size``).
            val_data: validation items, averaged every ``val_every`` steps; None: no validation.
            resume: True: continue from the newest checkpoint under ``out_dir`` (none: start
                fresh); a path: from that run or checkpoint directory (none there: error).
                Module, optimizer, scheduler, every rank's RNG and the callbacks' state are restored.

        Returns:
            ``{"steps", "seconds", "steps_per_s", "final_loss", "resumed_from"}``.
        """
        self.rank, self.world = distributed.init()
        module.trainer = self
        module.to(self.device)
        optimizer, scheduler = module.configure_optimizers(self.optim)
        seed_everything(self.seed + self.rank)
        resumed_from = self._resume(resume, module, optimizer, scheduler)
        step_fn: nn.Module = _TrainingStep(module)
        if self.world > 1:
            step_fn = nn.parallel.DistributedDataParallel(step_fn)
        loader = self._loader(train_data, start=self.step * self.accumulate)
        batches = prefetched(iter(loader)) if self.prefetch else iter(loader)
        module.on_fit_start()
        self._emit("on_fit_start", module)
        if self.logger is not None and self.is_main:
            self.logger.log_event("fit_start", {"step": self.step, "resumed_from": resumed_from})
        t0, s0 = time.perf_counter(), self.step
        module.train()
        while self.step < self.max_steps and not self.should_stop:
            outputs = self._train_step(module, step_fn, batches, optimizer, scheduler)
            self.step += 1
            outputs["lr"] = optimizer.param_groups[0]["lr"]
            module.on_train_batch_end(outputs, self.step)
            self._emit("on_train_batch_end", module, outputs, self.step)
            self.history.append({"step": self.step, **outputs})
            if (
                self.logger is not None
                and self.is_main
                and (self.step % self.log_every == 0 or self.step == self.max_steps)
            ):
                rate = (self.step - s0) / max(time.perf_counter() - t0, 1e-9)
                self.logger.log_scalars("train", self.step, {**outputs, "steps_per_s": rate})
            if val_data is not None and self.val_every and self.step % self.val_every == 0:
                self.validate(module, val_data)
            if self.checkpoint_every and self.step % self.checkpoint_every == 0:
                self.save(module, optimizer, scheduler)
        if self.checkpoint_root is not None and (
            not self.checkpoint_every or self.step % self.checkpoint_every
        ):
            self.save(module, optimizer, scheduler)
        module.on_fit_end()
        self._emit("on_fit_end", module)
        elapsed = time.perf_counter() - t0
        return {
            "steps": self.step,
            "seconds": elapsed,
            "steps_per_s": (self.step - s0) / max(elapsed, 1e-9),
            "final_loss": self.history[-1]["loss"] if self.history else None,
            "resumed_from": resumed_from,
        }

    def _train_step(
        self, module: PolicyModule, step_fn: nn.Module, batches: Any, optimizer: Any, scheduler: Any
    ) -> dict[str, float]:
        sums: dict[str, float] = {}
        for micro in range(self.accumulate):
            batch = module.transfer_batch(next(batches), self.device)
            sync = micro == self.accumulate - 1 or self.world == 1
            no_sync = step_fn.no_sync() if not sync else contextlib.nullcontext()
            with no_sync, self._autocast():
                out = step_fn(batch, self.step)
            if "loss" not in out:
                raise ValueError(f"{type(module).__name__}.training_step must return a 'loss'")
            (out["loss"].float() / self.accumulate).backward()
            for k, v in out.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach().float()) / self.accumulate
        params = [p for p in module.parameters() if p.grad is not None]
        if self.grad_clip:
            sums["grad_norm"] = float(torch.nn.utils.clip_grad_norm_(params, self.grad_clip))
        optimizer.step()
        if scheduler is not None:
            scheduler.step()
        optimizer.zero_grad(set_to_none=True)
        return distributed.all_mean(sums)

    def _autocast(self) -> Any:
        if self.precision == "bf16":
            return torch.autocast(self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def _loader(self, data: Dataset, start: int) -> DataLoader:
        sampler = ResumableBatchSampler(
            len(data),
            self.batch_size,
            self.seed,
            self.rank,
            self.world,
            start,  # type: ignore[arg-type]
        )
        # A private generator keeps worker seeding from consuming the global RNG.
        return DataLoader(
            data,
            batch_sampler=sampler,
            num_workers=self.num_workers,
            generator=torch.Generator().manual_seed(self.seed),
            persistent_workers=self.num_workers > 0,
        )

    @torch.no_grad()
    def validate(self, module: PolicyModule, data: Dataset) -> dict[str, float]:
        """Average ``validation_step`` over up to ``val_batches`` fixed batches (the training RNG
        stream is left as it was).

        Args:
            module: the module to validate (back in train mode afterwards).
            data: validation items, in order (no shuffling).

        Returns:
            ``{"val_<metric>": mean over batches and ranks}``, also appended to ``val_history``.
        """
        module.eval()
        state = torch.get_rng_state()  # validation must not shift the training RNG stream
        torch.manual_seed(self.seed + 12345)
        loader = DataLoader(data, batch_size=self.batch_size, shuffle=False)
        sums: dict[str, float] = {}
        n = 0
        limit = self.val_batches or None
        for i, batch in enumerate(itertools.islice(loader, limit)):
            with self._autocast():
                out = module.validation_step(module.transfer_batch(batch, self.device), i)
            for k, v in out.items():
                sums[f"val_{k}"] = sums.get(f"val_{k}", 0.0) + float(v.float())
            n += 1
        torch.set_rng_state(state)
        module.train()
        metrics = distributed.all_mean({k: v / max(n, 1) for k, v in sums.items()})
        self.val_history.append({"step": self.step, **metrics})
        module.on_validation_end(metrics, self.step)
        self._emit("on_validation_end", module, metrics, self.step)
        if self.logger is not None and self.is_main:
            self.logger.log_scalars("val", self.step, metrics)
        return metrics

    # ------------------------------------------------------------------------------------
    def save(self, module: PolicyModule, optimizer: Any, scheduler: Any) -> Path | None:
        """Write a checkpoint of the current step (collective: every rank must call it)."""
        if self.checkpoint_root is None:
            return None
        rng = distributed.gather_tensors(rng_state())
        path = None
        if self.is_main and hasattr(self.logger, "flush"):
            self.logger.flush()  # every scalar up to this step is on disk before the checkpoint is
        if self.is_main:
            extra = {
                "world_size": self.world,
                "module": type(module).__qualname__,
                "hparams": module.hparams(),
                "history_tail": self.history[-1:],
                "callbacks": self._callback_states(),
            }
            path = ckpt.save_checkpoint(
                self.checkpoint_root,
                self.step,
                module,
                optimizer,
                scheduler,
                rng,
                extra,
                keep=self.keep_checkpoints,
            )
            self._emit("on_checkpoint", module, path, self.step)
        if self.world > 1:
            dist.barrier()
        return path

    def _resume(
        self, resume: bool | str | Path, module: PolicyModule, optimizer: Any, scheduler: Any
    ) -> str | None:
        if resume is False or resume is None:
            return None
        where = self.out_dir if resume is True else Path(resume)
        path = ckpt.latest_checkpoint(where) if where is not None else None
        if path is None:
            if resume is True:
                return None  # nothing to resume yet: start fresh
            raise ValueError(f"resume={str(resume)!r}: no checkpoint found there")
        state, rng = ckpt.load_checkpoint(path, module, optimizer, scheduler)
        if state.get("world_size", 1) != self.world:
            raise ValueError(
                f"checkpoint {str(path)!r} was written by {state.get('world_size')} processes; "
                f"resume with --devices {state.get('world_size')} (got {self.world})"
            )
        prefix = f"rank{self.rank}."
        set_rng_state({k[len(prefix) :]: v for k, v in rng.items() if k.startswith(prefix)})
        self.step = int(state["step"])
        saved = state.get("callbacks", {})
        for key, cb in self._keyed_callbacks().items():
            if key in saved and hasattr(cb, "load_state_dict"):
                cb.load_state_dict(saved[key])
        return str(path)

    def _keyed_callbacks(self) -> dict[str, Any]:
        """Callbacks by ``state_key``; a repeated key gets ``#2``, ``#3``... in list order."""
        keyed: dict[str, Any] = {}
        for cb in self.callbacks:
            base = getattr(cb, "state_key", type(cb).__qualname__)
            key, n = base, 1
            while key in keyed:
                n += 1
                key = f"{base}#{n}"
            keyed[key] = cb
        return keyed

    def _callback_states(self) -> dict[str, dict[str, Any]]:
        return {key: cb.state_dict() for key, cb in self._keyed_callbacks().items() if hasattr(cb, "state_dict")}

    def _emit(self, event: str, module: PolicyModule, *args: Any) -> None:
        """Call hook ``event`` of every callback whose rank contract includes this rank."""
        for cb in self.callbacks:
            if self.is_main or not getattr(cb, "rank_zero_only", True):
                getattr(cb, event)(self, module, *args)
