"""LeRobot's own ``lerobot-rollout`` entry drives the simulated SO-101 with the safe tiny π0.

The unfiltered run (``--policy.safety.cbf_fm=false``, the same checkpoint) carries the tool into the
keep-out sphere; the safe run never does — measured by the simulator from MuJoCo's site positions —
and its sentry recording loads back as a LeRobotDataset.
"""

from __future__ import annotations

import json
import sys

import numpy as np
from lerobot_plugin_data import CAMERA_CLI, ZONE


def _rollout(monkeypatch, policy_dir, log_path, *extra):
    from lerobot.scripts import lerobot_rollout

    argv = [
        "lerobot-rollout", f"--policy.path={policy_dir}", "--policy.device=cpu", "--robot.type=barrierflow_so101_sim",
        f"--robot.cameras={CAMERA_CLI}", f"--robot.barriers=[{json.dumps(ZONE)}]", f"--robot.log_path={log_path}",
        "--task=put the cube in the bowl", "--return_to_initial_position=false", "--play_sounds=false", *extra,
    ]
    monkeypatch.setattr(sys, "argv", argv)
    lerobot_rollout.main()
    log = json.loads(log_path.read_text())
    return np.array([step["sphere_0"] for step in log["h"]]), log


def test_rollout_keeps_the_arm_out_where_the_unfiltered_policy_enters(monkeypatch, tmp_path, safe_dir, spy):
    unfiltered, _ = _rollout(
        monkeypatch, safe_dir, tmp_path / "free.json", "--duration=8",  # wall clock: room for a loaded CPU
        "--policy.safety.cbf_fm=false", "--policy.safety.e2e=false",
    )
    assert len(unfiltered) >= 5 and unfiltered.min() < 0  # the tool went into the sphere

    root = tmp_path / "dataset"
    safe, log = _rollout(
        monkeypatch, safe_dir, tmp_path / "safe.json", "--duration=4", "--strategy.type=sentry",
        "--dataset.repo_id=local/rollout_safe_sim", f"--dataset.root={root}", "--dataset.push_to_hub=false",
        "--dataset.video=false", "--dataset.fps=30",
    )
    assert len(safe) >= 5 and safe.min() >= 0  # every executed step outside the sphere (MuJoCo)
    report = spy[-1].safety_report
    assert report["chunks"] >= 1 and report["rejected_chunks"] == 0
    assert report["e2e_corrected_actions"] >= 0

    from lerobot.datasets import LeRobotDataset

    from barrierflow.sim.envs.so101_pick_place import SO101PickPlaceEnv

    dataset = LeRobotDataset("local/rollout_safe_sim", root=root)
    assert dataset.num_frames >= 1
    frame = dataset[0]
    assert frame["action"].shape == (6,) and frame["observation.images.front"].shape == (3, 32, 32)
    recorded = np.stack([dataset[i]["action"].numpy() for i in range(dataset.num_frames)])
    sent = np.array(log["commands"])
    # the recorded actions are the policy's commands; the robot received them clipped to its joint range
    bounds = SO101PickPlaceEnv(cameras=()).action_space
    np.testing.assert_allclose(np.clip(recorded, bounds.low, bounds.high), sent[: len(recorded)], atol=1e-3)
