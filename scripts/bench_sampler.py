"""Thin wrapper: ``barrierflow bench sampler`` (pass its options, e.g. --json)."""

import sys

from barrierflow.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["bench", "sampler", *sys.argv[1:]]))
