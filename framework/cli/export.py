"""``barrierflow export RUN_DIR --out DIR [--step N] [--force]``: a weights-only copy of a
``barrierflow fit`` run, for shipping.

Writes ``DIR/config.json``, ``DIR/summary.json`` (when the run has one) and
``DIR/checkpoints/step_XXXXXX/`` with ``model.safetensors`` holding only the tensors the
sampling policy uses (the native policy: the EMA weights when ``policy.ema_decay > 0``, else the
trained ones) and ``state.json`` (``"weights_only": true``), from the run's newest valid
checkpoint or ``--step N``. No optimizer moments or RNG state: a fraction of the size,
``barrierflow eval DIR`` (or a recipe whose ``eval.checkpoint`` is DIR) samples exactly as the
run does, and ``barrierflow fit --resume`` refuses it (resume the original run instead).

DIR is built in a hidden sibling and renamed into place: an error or Ctrl-C leaves nothing
half-written. An existing DIR is refused unless ``--force``, which replaces it in one swap.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from barrierflow.cli.common import plain_help


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``export`` sub-command."""
    p = sub.add_parser(
        "export",
        help="write a weights-only copy of a fit run (for shipping)",
        description=plain_help(__doc__),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("run", metavar="RUN_DIR", help="a `barrierflow fit` run directory")
    p.add_argument("--out", required=True, metavar="DIR", help="the export's directory")
    p.add_argument("--step", type=int, metavar="N", help="export checkpoint step N (default: the newest valid)")
    p.add_argument("--force", action="store_true", help="replace an existing --out")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Export, then print what was written and the size before → after."""
    from barrierflow.training.export import export_run

    print(f"exporting {args.run} -> {args.out} ...", flush=True)
    info = export_run(Path(args.run), Path(args.out), args.step, args.force)
    print(
        f"{info['out']}: step {info['step']} from {info['source']}, {info['tensors']} tensors, "
        f"{_mb(info['bytes_before'])} -> {_mb(info['bytes_after'])} (weights only, cannot resume training)"
    )
    return 0


def _mb(n: int) -> str:
    return f"{n / 1e6:.2f} MB"
