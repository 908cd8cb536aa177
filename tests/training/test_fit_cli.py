"""`barrierflow fit` / `logs` end to end, and recipe validation errors."""

from __future__ import annotations

import json

import pytest
import yaml

from barrierflow.cli.main import main
from barrierflow.config import ConfigError, load_recipe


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


def test_fit_layout_resume_and_logs(recipe, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["fit", str(recipe), "--out", str(out)]) == 0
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
    assert main(["fit", str(recipe), "--out", str(out), "--resume", "--set", "train.steps=8"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 8 and summary["resumed_from"].endswith("step_000006")
    assert (out / "log.resume-step_000006.mcap").is_file()
    capsys.readouterr()
    assert main(["logs", str(out)]) == 0
    text = capsys.readouterr().out
    assert "loss" in text and "val_loss" in text
    assert (out / "plots" / "loss.png").stat().st_size > 1000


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


def test_lerobot_types_route_to_adapter(recipe, monkeypatch):
    import barrierflow.policies.lerobot.module as lr
    import barrierflow.training.fit as fit

    seen = {}

    def fake(cfg, meta):
        seen["type"], seen["fps"] = cfg.type, meta.fps
        raise ValueError("stop here")

    monkeypatch.setattr(lr, "build_policy_module", fake)
    r = load_recipe(recipe, ["policy.type=pi0"])
    from barrierflow.training.lerobot_data import open_metadata

    with pytest.raises(ValueError, match="stop here"):
        fit.build_module(r, open_metadata(r.train.dataset))
    assert seen == {"type": "pi0", "fps": 10}
