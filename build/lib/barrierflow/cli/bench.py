"""``barrierflow bench KIND [--json]``: benchmarks measured side by side in one run."""

from __future__ import annotations

import argparse
import importlib
import json

# benchmark name -> module under barrierflow.bench exposing ``run(args) -> dict`` and
# optionally ``add_arguments(parser)``.
BENCHMARKS: dict[str, str] = {
    "sampler": "barrierflow.bench.sampler",
    "kinematics": "barrierflow.bench.kinematics",
    "safety": "barrierflow.bench.safety",
    "sim": "barrierflow.bench.sim",
    "train": "barrierflow.bench.train",
}


def register(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("bench", help="run a benchmark (sampler, kinematics, safety, sim, train)")
    kinds = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name, module_name in BENCHMARKS.items():
        p = kinds.add_parser(name, help=f"{name} benchmark")
        p.add_argument("--json", action="store_true", help="print one JSON object")
        p.set_defaults(func=_run, bench_module=module_name)
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as err:
            if err.name != module_name:
                raise
            p.set_defaults(func=_missing)
            continue
        if hasattr(module, "add_arguments"):
            module.add_arguments(p)


def _missing(args: argparse.Namespace) -> int:
    raise ValueError(f"benchmark {args.benchmark!r} is not available in this installation")


def _run(args: argparse.Namespace) -> int:
    module = importlib.import_module(args.bench_module)
    result = module.run(args)
    if args.json:
        print(json.dumps(result))
    elif hasattr(module, "format_table"):
        print(module.format_table(result))
    else:
        print(json.dumps(result, indent=2))
    return 0
