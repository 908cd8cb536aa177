"""`barrierflow eval` end to end on a tiny SO-101 run (collect → fit → eval)."""

from __future__ import annotations

import json

import pytest
import torch

from barrierflow.cli.main import main
from barrierflow.config import load_recipe
from barrierflow.evaluation.rollout import policy_observation
from barrierflow.sim.collect import make_env

SMALL = ["--set", "env.image_size=[32,32]", "--set", "env.max_episode_steps=200"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    data, run = root / "data", root / "run"
    assert main(["collect", "so101_pick_place", "--episodes", "2", "--out", str(data), "--no-progress", *SMALL]) == 0
    fit = [
        "fit", "so101_pick_place", "--dataset", str(data), "--out", str(run), "--no-progress", *SMALL,
        "--set", "train.steps=4", "--set", "train.batch_size=4", "--set", "train.val_every=4",
        "--set", "train.checkpoint_every=4", "--set", "policy.d_model=32", "--set", "policy.n_layers=1",
        "--set", "policy.image_size=16", "--set", "policy.cnn_channels=[8]",
    ]
    assert main(fit) == 0
    return run, data


def test_eval_compares_safety_modes_side_by_side(run_dir, capsys):
    run, _ = run_dir
    modes = ["none", "cbf_fm", "e2e_cbf", "cbf_fm+e2e"]
    args = ["eval", str(run), "--episodes", "1", "--no-progress", "--json", "--set", "env.max_episode_steps=12",
            "--modes", *modes]
    assert main(args) == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"]
    assert [r["mode"] for r in rows] == modes
    saved = json.loads((run / "eval" / "results.json").read_text())
    assert len(saved["episodes"]) == 4 and all(e["steps"] == 12 for e in saved["episodes"])
    assert (run / "eval" / "eval.png").stat().st_size > 0


def test_eval_observation_matches_the_training_features(run_dir):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    _, data = run_dir
    recipe = load_recipe("so101_pick_place", ["env.image_size=[32,32]"])
    env = make_env(recipe)
    obs, info = env.reset(seed=0)
    ours = policy_observation(obs, info["task"])
    frame = LeRobotDataset(recipe.dataset.repo_id, root=data)[0]
    for key, value in ours.items():
        if key == "task":
            assert value == frame["task"]
            continue
        assert key in frame, key
        shape = tuple(frame[key].shape)
        assert tuple(value.shape) in (shape, shape[1:] + shape[:1]), (key, value.shape, shape)  # HWC vs CHW
        assert value.dtype in (torch.float32, torch.uint8)


def test_eval_rejects_a_non_run_directory(tmp_path, capsys):
    assert main(["eval", str(tmp_path)]) == 2
    assert "config.json" in capsys.readouterr().err
