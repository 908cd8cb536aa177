"""DDP on gloo with 2 CPU processes equals one process on the combined batch."""

from __future__ import annotations

import pytest
import torch
from ddp_worker import train
from safetensors.torch import load_file
from tiny import DictData, Regressor

from barrierflow.training import Trainer, distributed
from barrierflow.training import checkpoint as ckpt


def test_two_process_ddp_matches_single_process(tmp_path):
    distributed.spawn(train, 2, str(tmp_path / "ddp"), 3, 4)
    train(str(tmp_path / "single"), 3, 8)
    r0 = load_file(str(tmp_path / "ddp" / "params_rank0.safetensors"))
    r1 = load_file(str(tmp_path / "ddp" / "params_rank1.safetensors"))
    single = load_file(str(tmp_path / "single" / "params_rank0.safetensors"))
    torch.manual_seed(0)
    start = Regressor(noisy=False).state_dict()
    for k in single:
        assert torch.equal(r0[k], r1[k]), k  # ranks stay in sync
        torch.testing.assert_close(r0[k], single[k], rtol=1e-5, atol=1e-6)
    assert all(not torch.equal(start[k], r0[k]) for k in r0)  # it did train
    last = ckpt.latest_checkpoint(tmp_path / "ddp")
    assert last.name == "step_000003"
    assert ckpt.read_state(last)["world_size"] == 2
    rng = load_file(str(last / "rng.safetensors"))
    assert {"rank0.torch", "rank1.torch"} <= set(rng)
    assert not torch.equal(rng["rank0.torch"], rng["rank1.torch"])  # per-rank streams


def test_all_mean_and_gather_on_gloo(tmp_path):
    """Bug caught (issue 10): all_mean reduced a CPU tensor whatever the backend (NCCL rejects
    it). On gloo with 2 processes the reduction must give the mean of both ranks' values."""
    import json

    from ddp_worker import reduce_metrics

    distributed.spawn(reduce_metrics, 2, str(tmp_path))
    record = json.loads((tmp_path / "reduced.json").read_text())
    assert record["world"] == 2 and record["device"] == "cpu"
    assert record["means"] == {"loss": 1.5, "grad_norm": 5.0}  # (1 + 2) / 2, (0 + 10) / 2
    assert record["gathered"] == {"rank0.x": [0.0, 0.0], "rank1.x": [1.0, 1.0]}
    assert distributed.all_mean({"loss": 3.0}) == {"loss": 3.0}  # no process group: identity


def test_resume_with_another_world_size_is_refused(tmp_path):
    """Bug caught (issue 14, untested): a checkpoint written by 2 processes holds each rank's RNG
    and its share of the data order; resuming it in one process must be refused, naming --devices."""
    distributed.spawn(train, 2, str(tmp_path / "ddp"), 2, 4)
    trainer = Trainer(max_steps=4, out_dir=tmp_path / "ddp", batch_size=8)
    with pytest.raises(ValueError, match=r"written by 2 processes; resume with --devices 2 \(got 1\)"):
        trainer.fit(Regressor(noisy=False), DictData(), resume=True)
    assert trainer.step == 0  # nothing trained
    assert ckpt.latest_checkpoint(tmp_path / "ddp").name == "step_000002"
