"""``barrierflow bench train``: training samples/s and peak memory on this machine for the
native policy (cached and streamed data) and (when the LeRobot adapters provide
``build_policy_module``) a tiny π0, in this process. ``--frames N ...`` measures ``barrierflow
fit`` of the SO-101 recipe's image policy instead, on synthetic SO-101-shaped datasets of N
frames with two 96×96 cameras (:func:`~barrierflow.training.synthetic.make_camera_dataset`),
one process per size and data path: peak RSS of the process and its workers, time from
process start to the first step, samples/s."""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import sys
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
    parser.add_argument(
        "--frames", type=int, nargs="+", metavar="N",
        help="measure `fit` on synthetic SO-101 camera datasets of N frames each (replaces the in-process rows)",
    )
    parser.add_argument(
        "--data", help="with --frames: where the datasets are written and reused (default: a temporary directory)"
    )
    parser.add_argument("--fit-steps", type=int, default=300, help="with --frames: optimizer steps per fit")
    parser.add_argument(
        "--modes", nargs="+", default=["stream"], choices=["stream", "stream_sync", "cache"],
        help="with --frames: data paths, train.cache false (stream; stream_sync: without train.prefetch's thread) / "
             "true (cache)",
    )
    parser.add_argument("--workers", type=int, default=0, help="with --frames: train.num_workers")
    parser.add_argument(
        "--stream-cache-mb", type=float, default=256.0, help="with --frames: train.stream_cache_mb (per worker)"
    )
    parser.add_argument(
        "--stream-decoded-mb", type=float, default=1024.0,
        help="with --frames: train.stream_decoded_mb (decoded frames kept, per worker)",
    )
    parser.add_argument("--recipe", default="so101_pick_place", help="with --frames: the recipe fitted")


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
    """Measure both policies on a scripted 12×12-image dataset made in a temp directory, or
    ``fit`` on camera datasets of ``args.frames`` frames."""
    if getattr(args, "frames", None):
        return run_fit(args)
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


def run_fit(args: argparse.Namespace) -> dict:
    """``fit`` of ``args.recipe``'s policy with both cameras, per dataset size and data path."""
    from barrierflow.training.synthetic import make_camera_dataset

    for name in ("frames", "fit_steps", "batch_size"):
        values = getattr(args, name)
        if min(values if isinstance(values, list) else [values]) < 1:
            raise ValueError(f"--{name.replace('_', '-')}={values}: must be >= 1")
    for name in ("workers", "stream_cache_mb", "stream_decoded_mb"):
        if not getattr(args, name) >= 0:
            raise ValueError(f"--{name.replace('_', '-')}={getattr(args, name)}: must be >= 0")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(args.data or tmp)
        for frames in args.frames:
            root = data / f"so101_cameras_{frames}"
            if not (root / "meta" / "info.json").is_file():
                if root.exists():
                    shutil.rmtree(root)  # a write that did not finish
                make_camera_dataset(root, frames)
            size = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
            for mode in args.modes:
                print(f"fit {args.recipe} on {frames} frames ({mode}) ...", file=sys.stderr, flush=True)
                row = {"frames": frames, "data": mode, "workers": args.workers, "dataset_mib": size / 2**20,
                       "stream_cache_mb": args.stream_cache_mb, "stream_decoded_mb": args.stream_decoded_mb}
                rows.append({**row, **_probe_fit(args, root, Path(tmp) / f"run_{frames}_{mode}", mode == "cache",
                                                 prefetch=mode != "stream_sync")})
    return {
        "device": "cuda" if torch.cuda.is_available() else "cpu",
        "recipe": args.recipe,
        "batch_size": args.batch_size,
        "steps": args.fit_steps,
        "fit": rows,
    }


def _probe_fit(args: argparse.Namespace, root: Path, out: Path, cache: bool, prefetch: bool = True) -> dict:
    """One ``fit`` in a child process (:mod:`barrierflow.bench.fit_probe`), its probe's report."""
    overrides = {
        "env.cameras": "[front,wrist]",
        "policy.use_images": "true",
        "train.steps": args.fit_steps,
        "train.batch_size": args.batch_size,
        "train.cache": str(cache).lower(),
        "train.prefetch": str(prefetch).lower(),
        "train.num_workers": args.workers,
        "train.stream_cache_mb": args.stream_cache_mb,
        "train.stream_decoded_mb": args.stream_decoded_mb,
        "train.checkpoint_every": 0,
    }
    argv = ["fit", args.recipe, "--dataset", str(root), "--out", str(out), "--overwrite", "--no-progress"]
    for key, value in overrides.items():
        argv += ["--set", f"{key}={value}"]
    launched = time.time()
    proc = subprocess.run(
        [sys.executable, "-m", "barrierflow.bench.fit_probe", *argv], capture_output=True, text=True
    )
    line = next((ln for ln in reversed(proc.stderr.splitlines()) if ln.startswith("FIT_PROBE ")), None)
    if proc.returncode or line is None:
        raise RuntimeError(f"barrierflow {' '.join(argv)} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    report = json.loads(line.removeprefix("FIT_PROBE "))
    shutil.rmtree(out, ignore_errors=True)
    return {
        "peak_rss_mib": report["peak_rss_mib"],
        "peak_pss_mib": report["peak_pss_mib"],
        "first_step_s": report["first_step_time"] - launched,
        "samples_per_s": report["steps_per_s"] * args.batch_size,
        "late_samples_per_s": report["late_steps_per_s"] * args.batch_size if report["late_steps_per_s"] else None,
    }


def format_table(result: dict) -> str:
    """Human-readable table."""
    if "fit" in result:
        lines = [
            f"fit {result['recipe']} on {result['device']}, batch {result['batch_size']}, {result['steps']} steps",
            "  frames  data         workers  cache MB  decoded MB  dataset MiB  peak RSS MiB  peak PSS MiB"
            "  first step s  samples/s  2nd half",
        ]
        for r in result["fit"]:
            lines.append(
                f"  {r['frames']:6d}  {r['data']:11}  {r['workers']:7d}  {r['stream_cache_mb']:8.0f}  "
                f"{r['stream_decoded_mb']:10.0f}  "
                f"{r['dataset_mib']:11.0f}  {r['peak_rss_mib']:12.0f}  {r['peak_pss_mib']:12.0f}  "
                f"{r['first_step_s']:12.1f}  {r['samples_per_s']:9.1f}  {r['late_samples_per_s'] or float('nan'):8.1f}"
            )
        return "\n".join(lines)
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
