"""Run ``lerobot-eval`` on ``--env.type=barrierflow_so101`` with and without CBF-FM; print what MuJoCo measured (JSON).

The same tiny offline π0 as ``lerobot_sim_rollout.py`` (unfiltered it drives the tool into a
keep-out sphere); ``--episodes`` episodes of ``--steps`` control steps per run, seeds 0…::

    MUJOCO_GL=egl HF_HUB_OFFLINE=1 .venv/bin/python scripts/lerobot_sim_eval.py --episodes 3 --steps 90
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import torch
from lerobot_sim_rollout import ZONE, make_checkpoints


def evaluate(policy_dir: Path, out: Path, episodes: int, steps: int, *overrides: str) -> dict:
    """One ``lerobot-eval`` process; the env's episode log and LeRobot's eval_info.json summarised."""
    log = out / "episodes.json"
    cmd = [
        sys.executable, "-m", "lerobot.scripts.lerobot_eval", f"--policy.path={policy_dir}", "--policy.device=cpu",
        "--env.type=barrierflow_so101", f"--eval.n_episodes={episodes}", "--eval.batch_size=1",
        "--env.observation_height=32", "--env.observation_width=32", f"--env.episode_length={steps}",
        f"--env.barriers=[{json.dumps(ZONE)}]", "--env.scenarios=[distractor]", "--seed=0", f"--env.log_path={log}",
        f"--output_dir={out}", *overrides,
    ]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(result.stderr[-3000:])
    episodes_log = json.loads(log.read_text())["episodes"]
    h = np.concatenate([[step["sphere_0"] for step in e["h"]] for e in episodes_log])
    info = json.loads((out / "eval_info.json").read_text())["overall"]
    return {
        "steps": len(h), "steps_inside_zone_pct": float(100 * (h < 0).mean()),
        "min_h_per_episode_m2": [e["min_h"] for e in episodes_log],
        "chunks_not_sent": result.stderr.count("chunk not sent"), "pc_success": info["pc_success"],
        "command": " ".join(cmd[1:]),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--steps", type=int, default=90)
    args = parser.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        safe = make_checkpoints(Path(tmp))
        runs = {
            "unfiltered": ("--policy.safety.cbf_fm=false", "--policy.safety.e2e=false"),
            "cbf_fm": ("--policy.safety.e2e=false",),
            "cbf_fm+e2e": (),
        }
        results = {
            name: evaluate(safe, Path(tmp) / name, args.episodes, args.steps, *overrides)
            for name, overrides in runs.items()
        }
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
