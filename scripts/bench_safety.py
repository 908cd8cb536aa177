"""Thin wrapper: ``barrierflow bench safety`` (pass its options, e.g. --json)."""

import sys

from barrierflow.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["bench", "safety", *sys.argv[1:]]))
