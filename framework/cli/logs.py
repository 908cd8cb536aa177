"""``barrierflow logs PATH``: summarise a run's MCAP log(s) and save loss/metric plots."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``logs`` sub-command."""
    p = sub.add_parser("logs", help="summarise a training log (MCAP) and plot losses")
    p.add_argument("path", help="a run directory (from `barrierflow fit`) or a .mcap file")
    p.add_argument("--plots", help="directory for PNG plots (default: <run>/plots)")
    p.set_defaults(func=run)


def collect_series(path: Path) -> tuple[dict[str, dict[str, list[tuple[int, float]]]], list]:
    """``({topic: {metric: [(step, value)]}}, events)`` from every log of a run."""
    from barrierflow.training.mcap_logger import read_messages

    files = [path] if path.is_file() else sorted(path.glob("log*.mcap"))
    if not files:
        raise ValueError(f"{str(path)!r}: no log*.mcap files (is it a `barrierflow fit` run?)")
    series: dict[str, dict[str, list[tuple[int, float]]]] = {}
    events: list[dict[str, Any]] = []
    for f in files:
        for topic, _t, msg in read_messages(f):
            if topic == "/events":
                events.append(msg)
            elif topic in ("/train", "/val"):
                for k, v in msg.items():
                    if k != "step" and isinstance(v, int | float):
                        series.setdefault(topic, {}).setdefault(k, []).append((msg["step"], v))
    for metrics in series.values():
        for k, pts in metrics.items():
            metrics[k] = sorted(dict(pts).items())  # a resumed segment overrides repeated steps
    return series, events


def run(args: argparse.Namespace) -> int:
    """Print the summary table and write ``<metric>.png`` plots."""
    path = Path(args.path)
    series, events = collect_series(path)
    plots = Path(args.plots) if args.plots else (path if path.is_dir() else path.parent) / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    print(f"{path}: {len(events)} events")
    print(f"{'topic':8} {'metric':16} {'points':>6} {'first':>10} {'last':>10} {'min':>10}")
    for topic, metrics in series.items():
        for k, pts in metrics.items():
            vals = [v for _, v in pts]
            print(
                f"{topic:8} {k:16} {len(pts):6d} {vals[0]:10.4g} {vals[-1]:10.4g} {min(vals):10.4g}"
            )
    written = save_plots(series, plots)
    print(f"plots: {', '.join(str(p) for p in written)}")
    return 0


def save_plots(series: dict[str, dict[str, list[tuple[int, float]]]], out: Path) -> list[Path]:
    """One PNG a metric name, train and val curves together."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({k for m in series.values() for k in m} - {"steps_per_s"})
    written = []
    for name in names:
        fig, ax = plt.subplots(figsize=(6, 3.5))
        for topic, metrics in series.items():
            if name in metrics:
                steps, vals = zip(*metrics[name], strict=True)
                ax.plot(steps, vals, label=f"{topic.strip('/')} {name}")
        if name.endswith(("loss", "mse", "mae")) and all(
            v > 0 for m in series.values() for _, v in m.get(name, [])
        ):
            ax.set_yscale("log")
        ax.set_xlabel("step")
        ax.legend()
        fig.tight_layout()
        file = out / f"{name}.png"
        fig.savefig(file, dpi=80)
        plt.close(fig)
        written.append(file)
    return written
