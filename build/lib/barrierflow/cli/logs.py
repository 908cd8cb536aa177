"""``barrierflow logs PATH``: summarise a run's MCAP log(s) and save loss/metric plots."""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from typing import Any

_SEGMENT = re.compile(r"^log\.resume-step_(\d+)(?:-(\d+))?\.mcap$")


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``logs`` sub-command."""
    p = sub.add_parser("logs", help="summarise a training log (MCAP) and plot losses")
    p.add_argument("path", help="a run directory (from `barrierflow fit`) or a .mcap file")
    p.add_argument("--plots", help="directory for PNG plots (default: <run>/plots)")
    p.set_defaults(func=run)


def segment_order(file: Path) -> tuple[int, int]:
    """Sort key of a run's logs: ``log.mcap`` first, then resumed segments by start step and
    by how often that step was resumed from (``-2``, ``-3``, ...)."""
    m = _SEGMENT.match(file.name)
    if m is None:
        return (-1, 0)
    return (int(m.group(1)), int(m.group(2) or 1))


def collect_series(
    path: Path, notes: list[str] | None = None
) -> tuple[dict[str, dict[str, list[tuple[int, float]]]], list]:
    """``({topic: {metric: [(step, value)]}}, events)`` from every log of a run. A log cut
    short by a killed process contributes what it holds; an unreadable one is skipped. Both
    are described in ``notes``."""
    from barrierflow.training.mcap_logger import read_log

    notes = [] if notes is None else notes
    if not path.exists():
        raise ValueError(f"{str(path)!r}: no such run directory or log file")
    files = [path] if path.is_file() else sorted(path.glob("log*.mcap"), key=segment_order)
    if not files:
        raise ValueError(f"{str(path)!r}: no log*.mcap files (is it a `barrierflow fit` run?)")
    series: dict[str, dict[str, list[tuple[int, float]]]] = {}
    events: list[dict[str, Any]] = []
    readable = 0
    for f in files:
        try:
            messages, complete = read_log(f)
        except ValueError as err:
            notes.append(f"skipped {err}")
            continue
        readable += 1
        if not complete:
            notes.append(f"{f.name}: cut short (killed run?), {len(messages)} messages read")
        for topic, _t, msg in messages:
            if topic == "/events":
                events.append(msg)
            elif topic in ("/train", "/val") and isinstance(msg.get("step"), int):
                for k, v in msg.items():
                    if k != "step" and isinstance(v, int | float):
                        series.setdefault(topic, {}).setdefault(k, []).append((msg["step"], v))
    if not readable:
        raise ValueError(f"{str(path)!r}: no readable log ({'; '.join(notes)})")
    for metrics in series.values():
        for k, pts in metrics.items():
            metrics[k] = sorted(dict(pts).items())  # a resumed segment overrides repeated steps
    return series, events


def run(args: argparse.Namespace) -> int:
    """Print the summary table and write ``<metric>.png`` plots."""
    path = Path(args.path)
    notes: list[str] = []
    series, events = collect_series(path, notes)
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    plots = Path(args.plots) if args.plots else (path if path.is_dir() else path.parent) / "plots"
    from barrierflow.training.checkpoint import check_writable

    check_writable(plots, "--plots")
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
