"""``barrierflow bench sampler``: ms per sample of unfiltered vs CBF-FM (closed form, QP) sampling.

Rows on a synthetic 6-D point robot (below), then ``recipe_rows``: the SO-101 and QArm recipes' own
filter on their real kinematics (see :mod:`barrierflow.bench.recipe_filter`).

H = 50, n = 6, 10 Euler steps, τ_s = 0.5; modes are measured side by side with interleaved
repeats (after a warm-up), median over repeats; ratios are to ``none`` for the same net and batch.
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import time
from typing import Any

import torch

H, N, STEPS, TAU_S, FPS = 50, 6, 10, 0.5, 30.0
MODES = ("none", "cbf_closed", "cbf_qp")
NETS = ("tiny", "pi0_expert")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``bench sampler``."""
    parser.add_argument("--repeats", type=int, default=5, help="timed repeats per mode (median reported)")
    parser.add_argument("--batches", type=int, nargs="+", default=[1, 64], help="batch sizes")
    parser.add_argument("--nets", nargs="+", default=list(NETS), choices=NETS, help="velocity networks")
    parser.add_argument("--budget-s", type=float, default=45.0,
                        help="stop repeating a (net, batch) after this many seconds (at least one repeat)")
    parser.add_argument("--threads", type=int, default=1,
                        help="torch and BLAS threads (1: no busy-wait contention on a shared 2-core CPU; 0: leave)")
    parser.add_argument("--vmax", type=float, default=10.0, help="velocity box bound (rad/s) of cbf_qp")
    parser.add_argument("--device", default="cpu", help="torch device of the nets and chunks: cpu or cuda")
    parser.add_argument("--recipes", nargs="*", default=["so101_pick_place", "qarm_table_cleanup"],
                        help="recipes whose real kinematics and safety get rows of their own (none: skip)")
    parser.add_argument("--recipe-chunks", type=int, default=12, help="risky and calm chunks per recipe")
    parser.add_argument("--recipe-set", action="append", default=[], metavar="KEY=VALUE",
                        help="override in the recipes' rows, as fit/eval --set (e.g. safety.terms=[...] adds a box)")


def make_net(name: str) -> torch.nn.Module:
    """The velocity network ``name`` (random weights, fixed seed)."""
    from barrierflow.bench._flows import ActionExpertTransformer, TinyVelocityMLP

    if name == "tiny":
        return TinyVelocityMLP(N, width=64, seed=0)
    if name == "pi0_expert":
        return ActionExpertTransformer(N, H, width=1024, layers=4, heads=16, ff=4096, seed=0)
    raise ValueError(f"--nets: unknown net {name!r}; expected one of {NETS}")


def make_callbacks(mode: str, vmax: float = 10.0) -> list[Any]:
    """Safety callbacks of ``mode``: none, CBF-FM closed form, CBF-FM QP (smoothing + velocity box)."""
    from barrierflow.kinematics import PointKinematics
    from barrierflow.registry import load_plugin

    CBFFM, Smoothing, SphereBarrier, VelocityBox = map(load_plugin, ("cbf_fm", "smoothing", "sphere", "velocity_box"))

    if mode == "none":
        return []
    kin = PointKinematics(N)
    barrier = SphereBarrier(torch.zeros(N), 1.0)
    terms = [Smoothing(1e-3, 1.0 / FPS), VelocityBox(-vmax, vmax, 1.0 / FPS)] if mode == "cbf_qp" else []
    return [CBFFM(barrier, kin, alpha=1.0, kappa=50.0, tau_s=TAU_S, terms=terms, condition="continuous")]


def _qp_ms(trace: Any, batch: int) -> float:
    """Mean QP solve time (ms, per chunk) over the steps where the CBF was active."""
    ms = trace.stack("solve_ms")
    ms = ms.reshape(ms.shape[0], -1)[:, 0]
    ms = ms[~torch.isnan(ms)]
    return float(ms.mean()) / batch if ms.numel() else float("nan")


def run(args: argparse.Namespace) -> dict[str, Any]:
    """Time every (net, batch, mode); returns ``{"rows": [...], ...}`` (issue 2 §5 schema)."""
    from barrierflow.bench._flows import num_params
    from barrierflow.flow import Sampler

    if args.repeats < 1:
        raise ValueError(f"--repeats={args.repeats}: expected >= 1")
    device = _device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    rows: list[dict[str, Any]] = []
    net_params: dict[str, int] = {}
    for net_name in args.nets:
        net = make_net(net_name).to(device)
        net_params[net_name] = num_params(net)
        samplers = {m: Sampler(net, STEPS, callbacks=make_callbacks(m, args.vmax), chunk_shape=(H, N)) for m in MODES}
        for batch in args.batches:
            gen = torch.Generator().manual_seed(0)
            for _ in range(3):  # warm-up: every code path at batch 1, then at this batch if affordable
                for m in MODES:
                    samplers[m].sample(z0=torch.randn(1, H, N, generator=gen).to(device))
            t0 = time.perf_counter()
            net(torch.randn(batch, H, N, generator=gen).to(device), torch.rand(batch, generator=gen).to(device))
            _sync(device)
            if (time.perf_counter() - t0) * STEPS < 2.0:
                for m in MODES:
                    with contextlib.suppress(ValueError):  # reported by the timed repeats
                        samplers[m].sample(z0=torch.randn(batch, H, N, generator=gen).to(device))
            times: dict[str, list[float]] = {m: [] for m in MODES}
            qp: dict[str, list[float]] = {m: [] for m in MODES}
            errors: dict[str, str] = {}
            t_start = time.perf_counter()
            for r in range(args.repeats):
                order = MODES if r % 2 == 0 else MODES[::-1]
                for m in order:
                    if m in errors:
                        continue
                    z0 = torch.randn(batch, H, N, generator=torch.Generator().manual_seed(r)).to(device)
                    t0 = time.perf_counter()
                    try:
                        _, trace = samplers[m].sample(z0=z0)
                        _sync(device)
                    except ValueError as err:  # reported in the row, the other modes go on
                        errors[m] = f"{type(err).__name__}: {err}"
                        continue
                    times[m].append((time.perf_counter() - t0) * 1e3 / batch)
                    if m == "cbf_qp":
                        qp[m].append(_qp_ms(trace, batch))
                if time.perf_counter() - t_start > args.budget_s:
                    break
            base = statistics.median(times["none"])
            for m in MODES:
                ms = statistics.median(times[m]) if times[m] else None
                row: dict[str, Any] = {
                    "batch": batch, "mode": m, "net": net_name,
                    "ms_per_sample": None if ms is None else round(ms, 4),
                    "ratio_to_unfiltered": 1.0 if m == "none" else (None if ms is None else round(ms / base, 4)),
                    "qp_ms_per_active_step": round(statistics.mean(qp[m]), 4) if qp[m] else None,
                    "repeats": len(times[m]),
                }
                if m in errors:
                    row["error"] = errors[m]
                rows.append(row)
    from barrierflow.bench.recipe_filter import run_recipe

    recipe_rows = [row for name in args.recipes
                   for row in run_recipe(name, args.recipe_chunks, STEPS, str(device), args.recipe_set)]
    return {
        "rows": rows,
        "recipe_rows": recipe_rows,
        "net_params": net_params,
        "config": {"H": H, "n": N, "steps": STEPS, "tau_s": TAU_S, "dt": 1.0 / FPS, "device": str(device),
                   "threads": torch.get_num_threads(),
                   "qp_ms_per_active_step": "mean QP solve ms per CBF-active step, per chunk (batch solve / B)"},
    }


def _device(name: str) -> torch.device:
    """``--device``: cpu, or cuda when this torch build sees a GPU."""
    try:
        device = torch.device(name)
    except RuntimeError as err:
        raise ValueError(f"--device={name!r}: expected cpu or cuda ({err})") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device={name!r}: CUDA is not available here (torch {torch.__version__}, "
                         f"built with CUDA {torch.version.cuda}); use --device cpu")
    if device.type not in ("cpu", "cuda"):
        raise ValueError(f"--device={name!r}: expected cpu or cuda")
    return device


def _sync(device: torch.device) -> None:
    """Wait for the device's queued work, so that a timing covers it (CUDA runs asynchronously)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def format_table(result: dict[str, Any]) -> str:
    """README-ready markdown table of ``run``'s result."""
    lines = ["| net (params) | batch | mode | ms/sample | × unfiltered | QP ms/active step |",
             "|---|---:|---|---:|---:|---:|"]
    for r in result["rows"]:
        p = result["net_params"].get(r["net"], 0) / 1e6
        qp = "—" if r["qp_ms_per_active_step"] is None else f"{r['qp_ms_per_active_step']:.3f}"
        if r["ms_per_sample"] is None:
            lines.append(f"| {r['net']} ({p:.2f}M) | {r['batch']} | {r['mode']} | failed | — | — |")
            continue
        lines.append(f"| {r['net']} ({p:.2f}M) | {r['batch']} | {r['mode']} | {r['ms_per_sample']:.3f} | "
                     f"{r['ratio_to_unfiltered']:.3f} | {qp} |")
    if result.get("recipe_rows"):
        lines += ["", "| recipe | chunks | unfiltered ms | added ms p50 | added ms p99 | kinematics / QP / overhead ms "
                  "| cuts per active step | safe | certified |", "|---|---|---:|---:|---:|---|---|---:|---:|"]
        for r in result["recipe_rows"]:
            b = r["breakdown_ms_mean"]
            cuts = ", ".join(f"{k}: {v}" for k, v in r["cuts_per_active_step"].items())
            lines.append(f"| {r['recipe']} | {r['chunks']} ({r['n']}) | {r['unfiltered_ms_p50']:.2f} | "
                         f"{r['added_ms_p50']:.2f} | {r['added_ms_p99']:.2f} | {b['kinematics']:.1f} / {b['qp']:.1f} / "
                         f"{b['python_and_tensor_overhead'] + b['outside_on_velocity']:.1f} | {cuts} | "
                         f"{r['safe_fraction']:.2f} | {r['certified_fraction']:.2f} |")
    return "\n".join(lines)
