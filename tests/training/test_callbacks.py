"""Trainer callbacks: state saved with checkpoints and restored on resume, the declared rank
contract, and the documented hook order."""

from __future__ import annotations

import json

import torch
from tiny import DictData, Regressor

from barrierflow.training import Callback, Trainer
from barrierflow.training import checkpoint as ckpt


class LossAverage(Callback):
    """Running mean of the training loss over every step of the run: state that must survive a resume."""

    def __init__(self) -> None:
        self.total, self.steps = 0.0, 0

    def on_train_batch_end(self, trainer, module, outputs, step) -> None:
        self.total += outputs["loss"]
        self.steps += 1

    def state_dict(self) -> dict:
        return {"total": self.total, "steps": self.steps}

    def load_state_dict(self, state: dict) -> None:
        self.total, self.steps = state["total"], state["steps"]


class Recorder(Callback):
    """Records every hook call in order."""

    def __init__(self, log: list) -> None:
        self.log = log

    def on_fit_start(self, trainer, module) -> None:
        self.log.append("on_fit_start")

    def on_train_batch_end(self, trainer, module, outputs, step) -> None:
        self.log.append(f"on_train_batch_end {step}")

    def on_validation_end(self, trainer, module, metrics, step) -> None:
        self.log.append(f"on_validation_end {step}")

    def on_checkpoint(self, trainer, module, path, step) -> None:
        self.log.append(f"on_checkpoint {step}")

    def on_fit_end(self, trainer, module) -> None:
        self.log.append("on_fit_end")

    def load_state_dict(self, state: dict) -> None:
        self.log.append("load_state_dict")


def _trainer(out, steps: int, callbacks: list) -> Trainer:
    return Trainer(max_steps=steps, out_dir=out, batch_size=8, checkpoint_every=2, callbacks=callbacks, seed=0)


def test_callback_state_survives_resume(tmp_path):
    """Bug caught: callbacks had no state_dict, so a resumed run's callback restarted from zero
    (its 'whole run' average covered only the steps after the resume). The resumed average must
    equal the one of an uninterrupted run, step for step."""
    whole = LossAverage()
    torch.manual_seed(0)
    _trainer(tmp_path / "whole", 6, [whole]).fit(Regressor(), DictData())
    first = LossAverage()
    torch.manual_seed(0)
    _trainer(tmp_path / "split", 4, [first]).fit(Regressor(), DictData())
    state = ckpt.read_state(ckpt.latest_checkpoint(tmp_path / "split"))
    assert state["callbacks"]["LossAverage"] == {"total": first.total, "steps": 4}
    resumed = LossAverage()
    _trainer(tmp_path / "split", 6, [resumed]).fit(Regressor(), DictData(), resume=True)
    assert resumed.steps == whole.steps == 6
    assert abs(resumed.total - whole.total) < 1e-9 * max(1.0, whole.total)
    json.dumps(state)  # the saved state is plain JSON


def test_two_callbacks_of_one_class_keep_their_own_state(tmp_path):
    """Two instances of one class must not overwrite each other's saved state."""
    a, b = LossAverage(), LossAverage()
    b.total = 100.0
    _trainer(tmp_path, 2, [a, b]).fit(Regressor(), DictData())
    saved = ckpt.read_state(ckpt.latest_checkpoint(tmp_path))["callbacks"]
    assert saved["LossAverage"]["total"] == a.total and saved["LossAverage#2"]["total"] == a.total + 100.0


def test_rank_contract():
    """Rank-zero-only callbacks are skipped on other ranks; ``rank_zero_only = False`` runs everywhere."""
    calls = []

    class Everywhere(Callback):
        rank_zero_only = False

        def on_fit_end(self, trainer, module) -> None:
            calls.append("everywhere")

    class MainOnly(Callback):
        def on_fit_end(self, trainer, module) -> None:
            calls.append("main")

    trainer = Trainer(max_steps=1, callbacks=[Everywhere(), MainOnly()])
    trainer.rank = 1
    trainer._emit("on_fit_end", Regressor())
    assert calls == ["everywhere"]
    trainer.rank = 0
    trainer._emit("on_fit_end", Regressor())
    assert calls == ["everywhere", "everywhere", "main"]


def test_hook_order_is_the_documented_one(tmp_path):
    """The order the callbacks module documents, on a resumed run with validation."""
    _trainer(tmp_path, 2, [Recorder([])]).fit(Regressor(), DictData())
    log: list = []
    trainer = Trainer(max_steps=5, out_dir=tmp_path, batch_size=8, checkpoint_every=2, val_every=3,
                      val_batches=1, callbacks=[Recorder(log)])
    trainer.fit(Regressor(), DictData(), DictData(n=8, seed=1), resume=True)
    assert log == [
        "load_state_dict", "on_fit_start",
        "on_train_batch_end 3", "on_validation_end 3",
        "on_train_batch_end 4", "on_checkpoint 4",
        "on_train_batch_end 5", "on_checkpoint 5",
        "on_fit_end",
    ]
