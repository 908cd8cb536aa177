"""`barrierflow fit` / `logs` end to end, and recipe validation errors."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
import torch
import yaml
from png_checks import read_png
from safetensors.torch import load_file

from barrierflow.cli.main import main
from barrierflow.config import ConfigError, load_recipe
from barrierflow.training.mcap_logger import read_messages


@pytest.fixture
def recipe(tmp_path, reach_root):
    path = tmp_path / "reach.yaml"
    path.write_text(
        yaml.safe_dump(
            {
                "name": "reach",
                "policy": {
                    "type": "native",
                    "chunk_size": 3,
                    "d_model": 32,
                    "n_layers": 1,
                    "n_heads": 2,
                    "image_size": 12,
                    "cnn_channels": [8],
                },
                "train": {
                    "dataset": str(reach_root),
                    "steps": 6,
                    "batch_size": 8,
                    "val_every": 3,
                    "val_batches": 1,
                    "checkpoint_every": 3,
                    "log_every": 2,
                    "progress": False,
                },
            }
        )
    )
    return path


def _train_steps(log: Path) -> list[int]:
    return [m["step"] for topic, _, m in read_messages(log) if topic == "/train"]


def test_fit_layout_resume_and_logs(recipe, tmp_path, capsys):
    """A run killed after its step-3 checkpoint and resumed trains only steps 4–6 and ends bit-identical (weights
    and optimizer state) to the uninterrupted run; a second resume extends it to 8 steps; ``logs`` plots it.
    Fails if resume restarts from scratch (steps 1–6 logged again), or restores the step counter without the
    weights, the optimizer moments or the RNG (then the final tensors differ)."""
    out = tmp_path / "run"
    assert main(["fit", str(recipe), "--out", str(out), "--set", "train.log_every=1"]) == 0
    assert sorted(p.name for p in out.iterdir()) == [
        "checkpoints",
        "config.json",
        "log.mcap",
        "summary.json",
    ]
    assert [p.name for p in sorted((out / "checkpoints").iterdir())] == [
        "step_000003",
        "step_000006",
    ]
    assert json.loads((out / "config.json").read_text())["train"]["steps"] == 6
    assert _train_steps(out / "log.mcap") == [1, 2, 3, 4, 5, 6]
    uninterrupted = {name: load_file(out / "checkpoints" / "step_000006" / f"{name}.safetensors")
                     for name in ("model", "optimizer")}
    shutil.rmtree(out / "checkpoints" / "step_000006")  # killed after the step-3 checkpoint
    assert main(["fit", str(recipe), "--out", str(out), "--resume", "--set", "train.log_every=1"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 6 and summary["resumed_from"].endswith("step_000003")
    assert _train_steps(out / "log.resume-step_000003.mcap") == [4, 5, 6]
    for name, tensors in uninterrupted.items():
        resumed = load_file(out / "checkpoints" / "step_000006" / f"{name}.safetensors")
        assert resumed.keys() == tensors.keys()
        assert all(torch.equal(resumed[k], tensors[k]) for k in tensors), name
    assert main(["fit", str(recipe), "--out", str(out), "--resume", "--set", "train.steps=8"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 8 and summary["resumed_from"].endswith("step_000006")
    assert _train_steps(out / "log.resume-step_000006.mcap") == [8]  # log_every 2 again
    capsys.readouterr()
    assert main(["logs", str(out)]) == 0
    text = capsys.readouterr().out
    assert "loss" in text and "val_loss" in text
    read_png(out / "plots" / "loss.png", (480, 280))  # 6 × 3.5 in at 80 dpi, not blank


def test_bad_keys_list_valid_keys(recipe, capsys):
    assert main(["fit", str(recipe), "--set", "train.stepz=3"]) == 2
    err = capsys.readouterr().err
    assert "train.stepz: unknown key for TrainConfig" in err and "'steps'" in err
    with pytest.raises(ConfigError, match=r"policy.kind: unknown key .* valid keys: .*'type'"):
        load_recipe(recipe, ["policy.kind=native"])
    with pytest.raises(ConfigError, match=r"policy\.type: expected one of"):
        load_recipe(recipe, ["policy.type=diffusion"])
    with pytest.raises(ConfigError, match=r"train\.batch_size: expected an integer"):
        load_recipe(recipe, ["train.batch_size=big"])
    with pytest.raises(ConfigError, match="divisible by n_heads"):
        load_recipe(recipe, ["policy.d_model=33"])
    with pytest.raises(ConfigError, match=r"train\.cache: expected true/false or 'auto', got 'maybe'"):
        load_recipe(recipe, ["train.cache=maybe"])
    with pytest.raises(ConfigError, match=r"train\.grad_clip: expected float or null"):
        load_recipe(recipe, ["train.grad_clip=abc"])


def test_lerobot_types_route_to_adapter(recipe, tmp_path):
    """``policy.type=pi0`` builds LeRobot's own PI0Policy (tiny) for the dataset's action and chunk sizes, and
    ``fit`` trains it end to end (fails if LeRobot types fall back to the native policy or lose the dataset's
    shapes on the way)."""
    from lerobot.policies.pi0.modeling_pi0 import PI0Policy

    import barrierflow.training.fit as fit
    from barrierflow.training.lerobot_data import open_metadata

    r = load_recipe(recipe, ["policy.type=pi0", "policy.overrides={tiny: true}"])
    meta = open_metadata(r.train.dataset)
    module = fit.build_module(r, meta)
    assert isinstance(module.policy, PI0Policy)
    assert module.policy.config.output_features["action"].shape == tuple(meta.features["action"]["shape"])
    assert module.policy.config.chunk_size == 3
    out = tmp_path / "pi0"
    argv = ["fit", str(recipe), "--out", str(out), "--set", "policy.type=pi0", "--set", "policy.overrides={tiny: true}",
            "--set", "train.steps=2", "--set", "train.val_every=0"]
    assert main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 2 and math.isfinite(summary["final_loss"])
    weights = load_file(out / "checkpoints" / "step_000002" / "model.safetensors")
    assert "policy.model.action_in_proj.weight" in weights
    assert weights["policy.model.action_in_proj.weight"].shape[1] == module.policy.config.max_action_dim
