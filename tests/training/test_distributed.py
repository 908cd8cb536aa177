"""DDP on gloo with 2 CPU processes equals one process on the combined batch."""

from __future__ import annotations

import torch
from ddp_worker import train
from safetensors.torch import load_file
from tiny import Regressor

from barrierflow.training import checkpoint as ckpt
from barrierflow.training import distributed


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
