"""`barrierflow export`: a weights-only copy of a fit run samples exactly like the run, holds no
training state, is found by evaluation, refuses to resume and is written atomically."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
import torch
import yaml
from safetensors.torch import load_file

from barrierflow.cli.main import main
from barrierflow.config import load_recipe
from barrierflow.evaluation.plan import resolve_source, shipped_checkpoint
from barrierflow.flow import Sampler
from barrierflow.policies.native import load_native_policy
from barrierflow.training import checkpoint as ckpt
from barrierflow.training import export
from barrierflow.training.lerobot_data import load_datasets, open_metadata

STEP = "step_000004"


def _recipe(folder: Path, reach_root: Path, ema: float) -> Path:
    path = folder / "reach.yaml"
    policy = {"type": "native", "chunk_size": 3, "d_model": 32, "n_layers": 1, "n_heads": 2, "image_size": 12,
              "cnn_channels": [8], "ema_decay": ema}
    train = {"dataset": str(reach_root), "steps": 4, "batch_size": 8, "val_every": 0, "checkpoint_every": 2,
             "progress": False}
    path.write_text(yaml.safe_dump({"name": "reach", "policy": policy, "train": train, "safety": {"method": "none"}}))
    return path


@pytest.fixture(scope="module")
def runs(tmp_path_factory, reach_root) -> dict[float, tuple[Path, Path]]:
    """``{ema_decay: (recipe, run directory)}`` of two 4-step native runs, with and without EMA."""
    out = {}
    for ema in (0.0, 0.9):
        folder = tmp_path_factory.mktemp(f"ema{ema}")
        recipe = _recipe(folder, reach_root, ema)
        assert main(["fit", str(recipe), "--out", str(folder / "run")]) == 0
        out[ema] = (recipe, folder / "run")
    return out


def _files(folder: Path) -> list[str]:
    return sorted(str(f.relative_to(folder)) for f in folder.rglob("*") if f.is_file())


def _size(folder: Path) -> int:
    return sum(f.stat().st_size for f in folder.rglob("*") if f.is_file())


@pytest.mark.parametrize("ema", [0.0, 0.9])
def test_export_samples_bit_identically_and_holds_only_sampling_weights(runs, reach_root, tmp_path, capsys, ema):
    """The export keeps exactly the sampling policy's tensors (EMA when on, else the trained ones) and
    samples bit-identically to the run for the same noise and observation. Fails if the wrong half of
    model.safetensors is kept, if optimizer/RNG files or entries survive, or if the loader misreads the form."""
    recipe, run = runs[ema]
    out = tmp_path / "shipped"
    capsys.readouterr()
    assert main(["export", str(run), "--out", str(out)]) == 0
    assert " MB -> " in capsys.readouterr().out
    assert _files(out) == ["checkpoints/step_000004/model.safetensors", "checkpoints/step_000004/state.json",
                           "config.json", "summary.json"]
    assert _size(out / "checkpoints") < 0.6 * _size(run / "checkpoints" / STEP)
    state = json.loads((out / "checkpoints" / STEP / "state.json").read_text())
    assert state["weights_only"] is True and state["source_step"] == 4 and state["step"] == 4
    assert "optimizer" not in state and "scheduler" not in state
    assert state["hparams"] == ckpt.read_state(run / "checkpoints" / STEP)["hparams"]

    full = load_file(run / "checkpoints" / STEP / "model.safetensors")
    kept = load_file(out / "checkpoints" / STEP / "model.safetensors")
    prefix = "ema." if ema else "policy."
    assert kept.keys() == {k[len(prefix):] for k in full if k.startswith(prefix)}
    assert all(torch.equal(kept[k], full[prefix + k]) for k in kept)

    meta = open_metadata(reach_root)
    data, _ = load_datasets(meta, {"action": [0, 1, 2]}, 0.0)
    batch = torch.utils.data.default_collate([data[i] for i in range(0, 40, 5)])
    z0 = torch.randn(8, 3, 2, generator=torch.Generator().manual_seed(3))
    original, exported = load_native_policy(run), load_native_policy(out)
    a, _ = Sampler(original, steps=original.num_steps).sample(observation=batch, z0=z0)
    b, _ = Sampler(exported, steps=exported.num_steps).sample(observation=batch, z0=z0)
    assert torch.equal(a, b)

    # found as a run directory and as a recipe's shipped checkpoint, like the run it came from
    assert ckpt.latest_checkpoint(out) == out / "checkpoints" / STEP
    assert ckpt.checkpoint_problem(out / "checkpoints" / STEP) is None
    assert resolve_source(str(out), [])[1] == out
    shipped = load_recipe(recipe, [f"eval.checkpoint={json.dumps(str(out))}"])
    assert shipped_checkpoint(shipped, recipe) == out


def test_export_refuses_to_resume(runs, tmp_path, capsys):
    """`fit --resume` on an export stops before any data is loaded or any file written (it has no
    optimizer state), and so does the Trainer given the checkpoint itself."""
    recipe, run = runs[0.9]
    out = tmp_path / "shipped"
    assert main(["export", str(run), "--out", str(out)]) == 0
    before = _files(out)
    capsys.readouterr()
    assert main(["fit", str(recipe), "--out", str(out), "--resume"]) == 2
    assert "weights-only" in capsys.readouterr().err
    assert _files(out) == before
    with pytest.raises(ValueError, match=r"weights-only .* no optimizer state"):
        ckpt.load_checkpoint(out / "checkpoints" / STEP, torch.nn.Linear(1, 1), None, None)


def test_existing_out_needs_force_and_is_replaced_whole(runs, tmp_path, capsys):
    """An existing --out is refused and left intact without --force; --force swaps in the new export
    (nothing of the old folder left); a folder that is not a run is never replaced; nor RUN_DIR itself."""
    _, run = runs[0.9]
    out = tmp_path / "shipped"
    assert main(["export", str(run), "--out", str(out)]) == 0
    (out / "marker").write_text("old")
    capsys.readouterr()
    assert main(["export", str(run), "--out", str(out)]) == 2
    assert "--out" in capsys.readouterr().err and (out / "marker").read_text() == "old"
    assert main(["export", str(run), "--out", str(out), "--step", "2", "--force"]) == 0
    assert _files(out) == ["checkpoints/step_000002/model.safetensors", "checkpoints/step_000002/state.json",
                           "config.json", "summary.json"]
    other = tmp_path / "notes"
    other.mkdir()
    (other / "keep.txt").write_text("mine")
    assert main(["export", str(run), "--out", str(other), "--force"]) == 2
    assert "not a run directory" in capsys.readouterr().err and _files(other) == ["keep.txt"]
    assert main(["export", str(run), "--out", str(run), "--force"]) == 2
    assert "RUN_DIR" in capsys.readouterr().err and (run / "checkpoints" / STEP / "optimizer.safetensors").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes", "shipped"]  # no temporary folder left


def test_interrupted_export_leaves_nothing_half_written(runs, tmp_path, monkeypatch):
    """Ctrl-C while writing leaves no --out and no temporary folder, and an existing --out untouched."""
    _, run = runs[0.9]
    out = tmp_path / "shipped"

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(export, "save_file", interrupted)
    assert main(["export", str(run), "--out", str(out)]) == 130
    assert list(tmp_path.iterdir()) == []
    monkeypatch.undo()
    assert main(["export", str(run), "--out", str(out)]) == 0
    before = {f: (out / f).read_bytes() for f in _files(out)}
    monkeypatch.setattr(export, "save_file", interrupted)
    assert main(["export", str(run), "--out", str(out), "--force", "--step", "2"]) == 130
    assert {f: (out / f).read_bytes() for f in _files(out)} == before
    assert [p.name for p in tmp_path.iterdir()] == ["shipped"]


def test_bad_inputs_are_named(runs, tmp_path, capsys):
    """No run, no checkpoint, a missing or damaged --step, and a policy type without a weights-only
    form each fail with an error naming the argument."""
    _, run = runs[0.9]

    def error(*args: str) -> str:
        capsys.readouterr()
        assert main(["export", *args, "--out", str(tmp_path / "out")]) == 2
        return capsys.readouterr().err

    assert "RUN_DIR" in error(str(tmp_path / "nowhere")) and "no config.json" in error(str(tmp_path))
    empty = tmp_path / "empty"
    empty.mkdir()
    shutil.copy(run / "config.json", empty / "config.json")
    assert "RUN_DIR" in error(str(empty)) and "no checkpoint" in error(str(empty))
    assert "--step 3" in error(str(run), "--step", "3")
    damaged = tmp_path / "damaged"
    shutil.copytree(run, damaged)
    model = damaged / "checkpoints" / STEP / "model.safetensors"
    model.write_bytes(model.read_bytes()[:-10])
    assert "--step 4: damaged checkpoint" in error(str(damaged), "--step", "4")
    planner = tmp_path / "planner"
    planner.mkdir()
    (planner / "config.json").write_text(json.dumps({"name": "maze", "policy": {"type": "planner"}}))
    assert "policy.type='planner' has no weights-only export" in error(str(planner))
    assert not (tmp_path / "out").exists()
