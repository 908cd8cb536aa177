"""Trainer: bit-exact resume, atomic checkpoints, accumulation, precision, callbacks."""

from __future__ import annotations

import contextlib
import json
import random

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from tiny import DictData, Regressor
from torch.optim.optimizer import register_optimizer_step_pre_hook

from barrierflow.training import Callback, Trainer
from barrierflow.training import checkpoint as ckpt


class Crash(Callback):
    """Raise after step ``k`` (its checkpoint is already on disk) to simulate a kill."""

    def __init__(self, k: int) -> None:
        self.k = k

    def on_train_batch_end(self, trainer, module, outputs, step) -> None:
        # exercise Python/NumPy RNG too: they are part of the restored state
        outputs["py"] = random.random() + float(np.random.rand())
        if step == self.k:
            raise KeyboardInterrupt("simulated kill")


def _trainer(tmp_path, **kw) -> Trainer:
    base = dict(max_steps=12, out_dir=tmp_path, batch_size=8, checkpoint_every=4, seed=3)
    return Trainer(**{**base, **kw})


def _run(tmp_path, resume=False, crash=None, **kw):
    torch.manual_seed(0)
    module = Regressor(dropout=0.2)
    trainer = _trainer(tmp_path, callbacks=[Crash(crash or 10**9)], **kw)
    with contextlib.suppress(KeyboardInterrupt):
        trainer.fit(module, DictData(), resume=resume)
    return trainer, module


def test_resume_is_bit_identical(tmp_path):
    full, full_module = _run(tmp_path / "a")
    _run(tmp_path / "b", crash=6)  # killed after step 6; last checkpoint is step 4
    assert [p.name for p in ckpt.list_checkpoints(tmp_path / "b" / "checkpoints")] == [
        "step_000004"
    ]
    resumed, resumed_module = _run(tmp_path / "b", resume=True)
    assert resumed.history[0]["step"] == 5
    want = {h["step"]: (h["loss"], h["py"], h["lr"]) for h in full.history}
    for h in resumed.history:
        assert (h["loss"], h["py"], h["lr"]) == want[h["step"]]  # exact, not approx
    for (k, a), b in zip(
        full_module.state_dict().items(), resumed_module.state_dict().values(), strict=True
    ):
        assert torch.equal(a, b), k


def test_checkpoint_layout_is_safetensors_and_json(tmp_path):
    _run(tmp_path, max_steps=4)
    path = ckpt.latest_checkpoint(tmp_path)
    assert sorted(p.name for p in path.iterdir()) == [
        "model.safetensors",
        "optimizer.safetensors",
        "rng.safetensors",
        "state.json",
    ]
    state = json.loads((path / "state.json").read_text())
    assert state["step"] == 4 and state["scheduler"]["last_epoch"] == 4
    opt = load_file(str(path / "optimizer.safetensors"))
    assert any(k.endswith("exp_avg_sq") for k in opt)
    assert "rank0.torch" in load_file(str(path / "rng.safetensors"))


def test_failed_save_leaves_no_partial_checkpoint(tmp_path, monkeypatch):
    import barrierflow.training.checkpoint as mod

    calls = {"n": 0}
    real = mod.save_file

    def flaky(tensors, filename):
        calls["n"] += 1
        if "optimizer" in filename:
            raise OSError("disk full")
        real(tensors, filename)

    monkeypatch.setattr(mod, "save_file", flaky)
    with pytest.raises(OSError, match="disk full"):
        _run(tmp_path, max_steps=4)
    root = tmp_path / "checkpoints"
    assert calls["n"] >= 2
    assert list(root.iterdir()) == []  # neither step_000004 nor a .tmp-* directory
    assert ckpt.latest_checkpoint(tmp_path) is None


def test_accumulation_matches_large_batch(tmp_path):
    torch.manual_seed(0)
    a = Regressor(noisy=False)
    b = Regressor(noisy=False)
    b.load_state_dict(a.state_dict())
    Trainer(max_steps=5, batch_size=16, seed=1).fit(a, DictData())
    # batch order: one 16-batch == two consecutive 8-batches of the same permutation
    t = Trainer(max_steps=5, batch_size=8, accumulate=2, seed=1)
    t._loader = _paired_loader(t)
    t.fit(b, DictData())
    for x, y in zip(a.parameters(), b.parameters(), strict=True):
        torch.testing.assert_close(x, y, rtol=1e-5, atol=1e-6)


def _paired_loader(t: Trainer):
    from torch.utils.data import DataLoader

    from barrierflow.training.data import ResumableBatchSampler

    def loader(data, start):
        big = ResumableBatchSampler(len(data), 16, t.seed)
        halves = (half for b in big for half in (b[:8], b[8:]))
        return DataLoader(data, batch_sampler=list(itertools_islice(halves, 10)))

    return loader


def itertools_islice(it, n):
    import itertools

    return itertools.islice(it, n)


class DtypeRegressor(Regressor):
    """Records the dtype of the forward's output at each step."""

    def training_step(self, batch: dict, step: int) -> dict[str, torch.Tensor]:
        self.forward_dtypes = [*getattr(self, "forward_dtypes", []), self.net(batch["x"]).dtype]
        return super().training_step(batch, step)


@pytest.mark.parametrize("precision", ["fp32", "bf16"])
def test_bf16_and_clipping_train(precision):
    """The forward runs in bfloat16 under ``precision="bf16"`` (float32 otherwise), and the gradient the
    optimizer steps with has norm min(‖g‖, max_norm) for the reported pre-clip norm ‖g‖ (fails if autocast is
    not applied, clipping is skipped or applied after the step, or the reported norm is not ‖g‖)."""
    torch.manual_seed(0)
    m = DtypeRegressor(noisy=False)
    stepped_norms = []

    def record(optimizer, args, kwargs):
        grads = [p.grad for p in m.parameters() if p.grad is not None]
        stepped_norms.append(float(torch.linalg.vector_norm(torch.stack([g.norm() for g in grads]))))

    t = Trainer(max_steps=30, batch_size=16, precision=precision, grad_clip=0.5)
    handle = register_optimizer_step_pre_hook(record)
    try:
        out = t.fit(m, DictData())
    finally:
        handle.remove()
    expected = torch.bfloat16 if precision == "bf16" else torch.float32
    assert len(m.forward_dtypes) == 30 and set(m.forward_dtypes) == {expected}
    reported = [h["grad_norm"] for h in t.history]
    assert len(stepped_norms) == 30 and max(stepped_norms) <= 0.5 * (1 + 1e-5)
    assert sum(r > 0.5 for r in reported) >= 5  # clipping was really exercised
    assert stepped_norms == pytest.approx([min(r, 0.5) for r in reported], rel=1e-4)
    assert out["final_loss"] < t.history[0]["loss"]


def test_validation_does_not_perturb_training(tmp_path):
    torch.manual_seed(0)
    a = Regressor()
    torch.manual_seed(0)
    b = Regressor()
    ta = Trainer(max_steps=6, batch_size=8)
    ta.fit(a, DictData())
    tb = Trainer(max_steps=6, batch_size=8, val_every=2, val_batches=2)
    tb.fit(b, DictData(), val_data=DictData(16, seed=1))
    assert [h["loss"] for h in ta.history] == [h["loss"] for h in tb.history]
    assert [v["step"] for v in tb.val_history] == [2, 4, 6]


def test_prefetched_yields_every_batch_in_order_and_raises_the_producers_error():
    """Bug caught: a prefetcher that drops, reorders or duplicates batches, swallows an error of the
    data path, or leaves its thread running (and reading ahead) after the consumer stops."""
    import threading

    from barrierflow.training.data import prefetched

    for depth in (1, 2, 5):
        assert list(prefetched(iter(range(50)), depth=depth)) == list(range(50))

    def failing():
        yield from range(3)
        raise OSError("truncated parquet file")

    got = []
    with pytest.raises(OSError, match="truncated parquet"):
        for b in prefetched(failing()):
            got.append(b)
    assert got == [0, 1, 2]

    read = []

    def endless():
        while True:
            read.append(len(read))
            yield read[-1]

    before = threading.active_count()
    batches = prefetched(endless(), depth=2)
    assert [next(batches) for _ in range(4)] == [0, 1, 2, 3]
    batches.close()
    assert threading.active_count() == before
    assert len(read) <= 4 + 2 + 1  # at most depth queued and one in flight beyond what was consumed


def test_prefetch_trains_bit_identically(tmp_path):
    """The same losses, RNG draws and weights with and without the prefetch thread (the module draws
    from the global RNG in its training step, the dataset does not)."""
    (plain, plain_module), (ahead, ahead_module) = (_run(tmp_path / str(p), prefetch=p) for p in (False, True))
    record = lambda t: [(h["loss"], h["py"], h["lr"]) for h in t.history]  # noqa: E731
    assert record(plain) == record(ahead)
    for (k, a), b in zip(plain_module.state_dict().items(), ahead_module.state_dict().values(), strict=True):
        assert torch.equal(a, b), k
