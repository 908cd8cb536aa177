"""``barrierflow plugins [--json]``: list the registered safety plugins."""

from __future__ import annotations

import argparse
import json

from barrierflow.registry import available_plugins


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("plugins", help="list registered barriers, QP terms and safety callbacks")
    parser.add_argument("--json", action="store_true", help="print a JSON list of plugins")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    infos = available_plugins()
    if args.json:
        print(json.dumps([i.to_dict() for i in infos]))
        return 0
    width = max((len(i.name) for i in infos), default=4)
    for info in infos:
        print(f"{info.name:<{width}}  {info.kind:<9}  {info.module:<40}  {info.description}")
    return 0
