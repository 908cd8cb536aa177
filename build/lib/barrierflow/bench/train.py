"""``barrierflow bench train``: training samples/s and peak memory on this machine for the
native policy (cached and streamed data) and (when the LeRobot adapters provide
``build_policy_module``) a tiny π0. Peak RSS is the process's; ``scripts/bench_fit_memory.py``
measures ``fit`` in one process per dataset size and data path."""

from __future__ import annotations

import argparse
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import torch


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Benchmark options."""
    parser.add_argument("--steps", type=int, default=20, help="timed optimizer steps")
    parser.add_argument("--batch-size", type=int, default=32, help="samples a step")
    parser.add_argument("--warmup", type=int, default=3, help="untimed steps first")


def _peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def _time_module(module: Any, data: Any, batch_size: int, steps: int, warmup: int) -> dict:
    from barrierflow.training import Trainer

    device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    rss0 = _peak_rss_mib()
    Trainer(max_steps=warmup, batch_size=batch_size, device=device).fit(module, data)
    t = Trainer(max_steps=warmup + steps, batch_size=batch_size, device=device)
    t.step = warmup
    t0 = time.perf_counter()
    t.fit(module, data)
    sec = time.perf_counter() - t0
    out = {
        "samples_per_s": steps * batch_size / sec,
        "steps_per_s": steps / sec,
        "params_M": sum(p.numel() for p in module.parameters()) / 1e6,
        "peak_rss_mib": _peak_rss_mib(),
        "peak_rss_growth_mib": _peak_rss_mib() - rss0,
        "final_loss": t.history[-1]["loss"],
    }
    if device.type == "cuda":
        out["peak_cuda_mib"] = torch.cuda.max_memory_allocated() / 2**20
    return out


def run(args: argparse.Namespace) -> dict:
    """Measure both policies on a scripted 12×12-image dataset made in a temp directory."""
    from barrierflow.config.policy import policy_config_from_dict, policy_type
    from barrierflow.training.lerobot_data import CachedDataset, load_datasets, open_metadata
    from barrierflow.training.streaming import StreamedDataset
    from barrierflow.training.synthetic import make_reach_dataset

    steps, bs, warm = (
        getattr(args, "steps", 20),
        getattr(args, "batch_size", 32),
        getattr(args, "warmup", 3),
    )
    result: dict[str, Any] = {
        "device": "cuda" if torch.cuda.is_available() else "cpu",
        "threads": torch.get_num_threads(),
        "batch_size": bs,
        "steps": steps,
    }
    with tempfile.TemporaryDirectory() as tmp:
        make_reach_dataset(Path(tmp) / "ds", episodes=4, length=20)
        meta = open_metadata(Path(tmp) / "ds")
        torch.manual_seed(0)
        native_type = policy_type("native")
        native = native_type.build_module(native_type.config(), meta)
        data, _ = load_datasets(meta, native.delta_indices(), 0.0)
        result["native"] = _time_module(native, CachedDataset(data), bs, steps, warm)
        torch.manual_seed(0)
        streamed = native_type.build_module(native_type.config(), meta)
        result["native_streamed"] = _time_module(
            streamed, StreamedDataset(meta, list(range(meta.total_episodes)), streamed.delta_indices()), bs, steps, warm
        )
        try:
            cfg = policy_config_from_dict({"type": "pi0", "chunk_size": 10, "overrides": {"tiny": True}})
            pi0 = policy_type("pi0").build_module(cfg, meta)
        except ImportError as err:
            result["pi0_tiny"] = {"skipped": f"the LeRobot policies are unavailable ({err})"}
        else:
            data, _ = load_datasets(meta, pi0.delta_indices(), 0.0)
            result["pi0_tiny"] = _time_module(pi0, CachedDataset(data), bs, steps, warm)
    return result


def format_table(result: dict) -> str:
    """Human-readable table."""
    lines = [
        f"train benchmark on {result['device']} ({result['threads']} threads), "
        f"batch {result['batch_size']}, {result['steps']} steps"
    ]
    for name in ("native", "native_streamed", "pi0_tiny"):
        r = result.get(name, {})
        if "skipped" in r:
            lines.append(f"  {name:15} skipped: {r['skipped']}")
        else:
            lines.append(
                f"  {name:15} {r['samples_per_s']:9.1f} samples/s  {r['params_M']:.2f} M params  "
                f"peak RSS {r['peak_rss_mib']:.0f} MiB (+{r['peak_rss_growth_mib']:.0f})"
            )
    return "\n".join(lines)
