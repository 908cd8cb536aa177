"""Thin wrapper: ``barrierflow demo`` (what ``make demo`` runs)."""

import sys

from barrierflow.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["demo", *sys.argv[1:]]))
