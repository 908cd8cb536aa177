"""Arguments shared by several sub-commands."""

from __future__ import annotations

import argparse
import contextlib
import re
import signal
import sys
import threading
from collections.abc import Iterator
from typing import Any


def add_overrides(parser: argparse.ArgumentParser, example: str) -> None:
    """``--set KEY=VALUE`` (repeatable) recipe overrides, collected in ``args.overrides``."""
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override a recipe value, e.g. {example} (repeatable)",
    )


@contextlib.contextmanager
def first_ctrl_c_stops() -> Iterator[threading.Event]:
    """While active, the first Ctrl-C sets the yielded event (the library finishes cleanly) and
    a second one raises KeyboardInterrupt (abort now); the previous handler is restored after."""
    stop = threading.Event()

    def on_sigint(signum: int, frame: Any) -> None:
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()
        print("\ninterrupt: finishing cleanly (Ctrl-C again to abort now)", file=sys.stderr)

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


def plain_help(doc: str | None) -> str:
    """A module docstring as ``--help`` text: its reStructuredText markup (``code``, :mod:`x`, a
    literal block's ``::``) dropped, the words kept."""
    text = re.sub(r":(?:mod|func|class|meth|data|attr):`~?([^`]+)`", r"\1", doc or "")
    text = re.sub(r"``([^`]+)``", r"\1", text)
    return re.sub(r"::$", ":", text, flags=re.MULTILINE)
