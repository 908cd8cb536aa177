"""torch.distributed helpers: gloo on CPU, NCCL on CUDA; launched by torchrun or spawn.

Launch N processes either with ``torchrun --nproc-per-node N -m barrierflow.cli.main fit
RECIPE`` (torchrun sets RANK/WORLD_SIZE/MASTER_ADDR) or with ``barrierflow fit RECIPE
--devices N``, which spawns N local workers through :func:`spawn`.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable
from typing import Any

import torch
import torch.distributed as dist


def env_world() -> tuple[int, int]:
    """``(rank, world_size)`` from the torchrun environment (``(0, 1)`` when unset)."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def init(backend: str | None = None) -> tuple[int, int]:
    """Join the process group described by the environment; returns ``(rank, world)``.

    With NCCL each process takes the GPU of its ``LOCAL_RANK`` as its current device, so that
    ``"cuda"`` tensors (the Trainer's, the collectives') land on it.
    """
    rank, world = env_world()
    if world > 1 and not dist.is_initialized():
        backend = backend or ("nccl" if torch.cuda.is_available() else "gloo")
        if backend == "nccl":
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", rank)))
        dist.init_process_group(backend, rank=rank, world_size=world)
    return rank, world


def collective_device() -> torch.device:
    """Where the process group's collectives run: the current GPU for NCCL (which rejects CPU
    tensors), the CPU otherwise (gloo)."""
    if dist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def free_port() -> int:
    """An unused local TCP port for MASTER_PORT."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _worker(rank: int, fn: Callable[..., Any], world: int, port: int, args: tuple) -> None:
    os.environ.update(
        RANK=str(rank),
        LOCAL_RANK=str(rank),
        WORLD_SIZE=str(world),
        MASTER_ADDR="127.0.0.1",
        MASTER_PORT=str(port),
    )
    try:
        fn(*args)
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()


def spawn(fn: Callable[..., Any], world: int, *args: Any) -> None:
    """Run ``fn(*args)`` in ``world`` local processes with the torchrun environment set.

    ``fn`` must be importable (a module-level function); a failing worker raises here.
    """
    import torch.multiprocessing as mp

    mp.spawn(_worker, args=(fn, world, free_port(), args), nprocs=world, join=True)


def all_mean(values: dict[str, float]) -> dict[str, float]:
    """Average scalar metrics over ranks (identity without a process group).

    Args:
        values: ``{name: value}``, the same names on every rank.

    Returns:
        ``{name: mean over ranks}`` as Python floats, on every rank. The reduction runs on
        :func:`collective_device` (float64), so it works under NCCL as under gloo.
    """
    if not (dist.is_available() and dist.is_initialized()) or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=collective_device())
    dist.all_reduce(t)
    t /= dist.get_world_size()
    return dict(zip(keys, t.cpu().tolist(), strict=True))


def gather_tensors(tensors: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Every rank's tensors, keyed ``rank<r>.<name>`` (same shapes on every rank), on the CPU;
    gathered as bytes on :func:`collective_device`."""
    if not (dist.is_available() and dist.is_initialized()):
        return {f"rank0.{k}": v for k, v in tensors.items()}
    out = {}
    world = dist.get_world_size()
    device = collective_device()
    for k in sorted(tensors):
        v = tensors[k]
        as_bytes = v.contiguous().reshape(-1).view(torch.uint8).to(device)
        parts = [torch.empty_like(as_bytes) for _ in range(world)]
        dist.all_gather(parts, as_bytes)
        for r, p in enumerate(parts):
            out[f"rank{r}.{k}"] = p.cpu().view(v.dtype).reshape(v.shape).clone()
    return out
