"""``barrierflow-lerobot-wrap BASE OUT``: a ``barrierflow_safe`` checkpoint from a LeRobot π0 / π0.5 / SmolVLA.

The safety section comes from a barrierflow recipe (``recipes/so101_pick_place.yaml`` by default,
``--set safety.alpha=3`` to override); the result runs with ``lerobot-rollout --policy.path=OUT``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from barrierflow.cli.main import run_reporting_errors
from barrierflow.config import load_recipe
from barrierflow.training.checkpoint import check_writable
from lerobot_policy_barrierflow.configuration_barrierflow_safe import SafetySection


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="barrierflow-lerobot-wrap", description=__doc__.splitlines()[0])
    parser.add_argument("base", help="the LeRobot checkpoint to wrap: a local directory or a hub id")
    parser.add_argument("out", help="where to write the safe checkpoint")
    parser.add_argument("--recipe", default="so101_pick_place", help="recipe whose safety section to use")
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="recipe overrides")
    parser.add_argument("--robot", default="so101", help="robot model the barriers see (so101 or qarm)")
    parser.add_argument("--e2e", action="store_true", help="also filter each executed action (E2E-CBF)")
    parser.add_argument("--tokenizer", help="a local tokenizer directory (offline π0 / π0.5)")
    parser.add_argument("--n-action-steps", type=int, help="actions executed per chunk (default: the policy's)")
    parser.add_argument("--device", default="cpu")
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script: 0, or 2 with ``error: <message>`` for a user's mistake (a missing
    folder, an unknown recipe, a hub id without network); a bug keeps its traceback."""
    args = build_parser().parse_args(argv)
    return run_reporting_errors(lambda: wrap(args), user_errors=(ValueError, FileNotFoundError))


def wrap(args: argparse.Namespace) -> int:
    """Write the safe checkpoint ``args.out`` around the LeRobot policy ``args.base``."""
    from lerobot_policy_barrierflow.modeling_barrierflow_safe import BarrierflowSafePolicy

    if args.tokenizer and not Path(args.tokenizer).expanduser().is_dir():
        raise ValueError(f"--tokenizer {args.tokenizer!r}: not a directory (expected a local tokenizer folder)")
    check_writable(Path(args.out).expanduser(), "out")
    recipe = load_recipe(args.recipe, args.set)
    safety = SafetySection.from_safety_config(recipe.safety, robot=args.robot, e2e=args.e2e)
    tokenizer = None
    if args.tokenizer:
        from transformers import AutoTokenizer

        tokenizer = AutoTokenizer.from_pretrained(args.tokenizer)
    policy = BarrierflowSafePolicy.wrap(
        args.base, safety, tokenizer=tokenizer, n_action_steps=args.n_action_steps, device=args.device
    )
    policy.save_pretrained(args.out)
    print(f"wrote {args.out}; run it with: lerobot-rollout --policy.path={args.out} --robot.type=...")
    return 0


if __name__ == "__main__":
    sys.exit(main())
