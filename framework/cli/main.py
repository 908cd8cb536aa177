"""The ``barrierflow`` command line: one sub-command a module, registered lazily."""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Callable, Sequence

# MuJoCo picks its GL backend at first import: default to headless EGL before anything loads it.
os.environ.setdefault("MUJOCO_GL", "egl")

# LeRobot warns, with a long traceback, when torchcodec cannot load FFmpeg; barrierflow stores
# images as PNG by default and LeRobot falls back to pyav for videos, so keep the console clean.
logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)

# sub-command name -> module under barrierflow.cli exposing ``register(subparsers)``;
# each module's register() adds its parser and sets ``func`` (args -> exit code).
COMMANDS: dict[str, str] = {
    "demo": "barrierflow.cli.demo",
    "plugins": "barrierflow.cli.plugins",
    "bench": "barrierflow.cli.bench",
    "collect": "barrierflow.cli.collect",
    "fit": "barrierflow.cli.fit",
    "eval": "barrierflow.cli.eval",
    "export": "barrierflow.cli.export",
    "logs": "barrierflow.cli.logs",
}


def build_parser() -> argparse.ArgumentParser:
    """Parser with every available sub-command (a missing optional module is skipped)."""
    parser = argparse.ArgumentParser(
        prog="barrierflow",
        description="Safe flow-matching robot policies: CBF-FM inside the denoising loop.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMANDS.values():
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name != module_name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the process exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    return run_reporting_errors(lambda: args.func(args))


def run_reporting_errors(
    command: Callable[[], int | None], user_errors: tuple[type[Exception], ...] = (ValueError,)
) -> int:
    """Run ``command``, the exit code convention of every barrierflow console script: a user's mistake (one of
    ``user_errors``) prints ``error: <message>`` and returns 2, Ctrl-C returns 130, a bug keeps its traceback."""
    try:
        return int(command() or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except user_errors as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
