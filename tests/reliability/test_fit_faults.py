"""`fit` faults: runs that must not mix, damaged datasets and checkpoints, bad recipes."""

from __future__ import annotations

import json
import os
import stat

import pytest
from faultlib import make_arm_dataset, tree_digest, write_recipe

from barrierflow.cli.main import main


def _fit(recipe, out, *extra) -> int:
    return main(["fit", str(recipe), "--out", str(out), *extra])


@pytest.fixture
def run(tmp_path, tiny_recipe):
    """A finished 4-step run (checkpoints at steps 2 and 4)."""
    out = tmp_path / "run"
    assert _fit(tiny_recipe, out) == 0
    return out


def test_a_run_directory_belongs_to_one_run(faults, run, tiny_recipe, tmp_path):
    """Bug caught: a second fit into the same --out overwrote the log and config and pruned
    the new checkpoints (defect 3); a changed lr/warm-up/architecture on --resume was accepted
    or wrote config.json before failing (defects 4, 5)."""
    before = tree_digest(run)
    faults.cli_error("fit into an existing run without --resume", ["fit", str(tiny_recipe), "--out", str(run)],
                     "--resume", "--overwrite", str(run))
    for key, value in [("train.lr", "1e-3"), ("train.warmup_steps", "3"), ("policy.d_model", "32"),
                       ("train.batch_size", "2"), ("train.dataset", json.dumps(str(tmp_path)))]:
        faults.cli_error(f"--resume with a changed {key}",
                         ["fit", str(tiny_recipe), "--out", str(run), "--resume", "--set", f"{key}={value}"],
                         key, "config.json", "train.steps")
    faults.record("refused runs leave the run untouched", tree_digest(run) == before)

    assert _fit(tiny_recipe, run, "--resume", "--set", "train.steps=6", "--set", "train.log_every=2") == 0
    summary = json.loads((run / "summary.json").read_text())
    faults.record("--resume with safe changes (steps, log_every) continues",
                  summary["steps"] == 6 and summary["resumed_from"].endswith("step_000004"))

    assert _fit(tiny_recipe, run, "--overwrite", "--set", "train.steps=2") == 0
    ckpts = sorted(p.name for p in (run / "checkpoints").iterdir())
    logs = sorted(p.name for p in run.glob("log*.mcap"))
    summary = json.loads((run / "summary.json").read_text())
    faults.record("--overwrite replaces the whole run", ckpts == ["step_000002"] and logs == ["log.mcap"]
                  and summary["steps"] == 2, detail=f"{ckpts} {logs}")


def test_resume_with_nothing_to_resume_is_refused(faults, tmp_path, tiny_recipe):
    """Bug caught: ``--resume`` into a missing or empty folder, or into a run stopped before its first checkpoint,
    silently trained a fresh run from step 0 (a mistyped --out cost the whole training)."""
    missing, empty, unsaved = tmp_path / "missing", tmp_path / "empty", tmp_path / "unsaved"
    empty.mkdir()
    unsaved.mkdir()
    (unsaved / "config.json").write_text("{}")
    for folder, names in [(missing, ("does not exist", "without --resume")),
                          (empty, ("holds no checkpoint", "without --resume")),
                          (unsaved, ("holds no checkpoint", "--overwrite"))]:
        faults.cli_error(f"--resume into a {folder.name} folder", ["fit", str(tiny_recipe), "--out", str(folder),
                                                                    "--resume"], "--resume", str(folder), *names)
    faults.record("a refused --resume creates and changes nothing", not missing.exists() and not any(empty.iterdir())
                  and sorted(p.name for p in unsaved.iterdir()) == ["config.json"])


def test_the_planners_fit_keeps_an_earlier_run_unless_overwritten(faults, tmp_path):
    """Bug caught: ``fit maze2d`` (the planner trains on its own data) wrote over an earlier run's folder."""
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "config.json").write_text("{}")
    faults.cli_error("fit maze2d into an earlier run", ["fit", "maze2d", "--out", str(run)], "already holds a run",
                     "--overwrite")
    faults.record("the refused fit leaves the earlier run", sorted(p.name for p in run.iterdir())
                  == ["checkpoints", "config.json"])


def test_dataset_for_another_robot_is_refused_before_work(faults, tmp_path):
    """Bug caught: the so101 recipe trained a 5-joint policy on a QArm dataset (defect 2)."""
    qarm = make_arm_dataset(tmp_path / "qarm", "qarm", 5)
    so101 = make_arm_dataset(tmp_path / "so101_4dof", "so101", 4)
    recipe = write_recipe(tmp_path / "r.yaml", qarm)
    for ds, names in [(qarm, ("'qarm'", "'so101'", str(qarm))), (so101, ("action shape [4]", "6"))]:
        out = tmp_path / f"out-{ds.name}"
        faults.cli_error(f"so101 recipe on a {ds.name} dataset",
                         ["fit", str(recipe), "--out", str(out), "--dataset", str(ds), "--set", "env.robot=so101"],
                         *names)
        faults.record(f"so101 recipe on {ds.name}: nothing written", not out.exists() or not any(out.iterdir()))


def _damage(root, kind):
    if kind == "data parquet truncated":
        f = next((root / "data").rglob("*.parquet"))
        f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])
    elif kind == "meta/episodes missing":
        for f in (root / "meta" / "episodes").rglob("*.parquet"):
            f.unlink()
    elif kind == "info.json truncated":
        f = root / "meta" / "info.json"
        f.write_text(f.read_text()[:40])
    elif kind == "info.json lists more episodes":
        f = root / "meta" / "info.json"
        info = json.loads(f.read_text())
        info["total_episodes"] += 1
        f.write_text(json.dumps(info))
    elif kind == "no meta/info.json":
        (root / "meta" / "info.json").unlink()


DAMAGE = ["data parquet truncated", "meta/episodes missing", "info.json truncated", "info.json lists more episodes",
          "no meta/info.json"]


def test_damaged_dataset_is_named_not_fetched(faults, tmp_path, tiny_recipe):
    """Bug caught: fit on a dataset without footers or meta/episodes tried the Hub (defect 1)."""
    for i, kind in enumerate(DAMAGE):
        root = make_arm_dataset(tmp_path / f"ds{i}", "so101", 6)
        _damage(root, kind)
        text = faults.cli_error(f"fit on a dataset with {kind}",
                                ["fit", str(tiny_recipe), "--dataset", str(root), "--out", str(tmp_path / f"o{i}")],
                                str(root))
        faults.record(f"{kind}: error does not mention the Hub", "hub" not in text.lower() and "offline" not in text)


def _corrupt(ckpt, kind):
    if kind == "model truncated":
        f = ckpt / "model.safetensors"
        f.write_bytes(f.read_bytes()[:-10])
    elif kind == "optimizer empty":
        (ckpt / "optimizer.safetensors").write_bytes(b"")
    elif kind == "state.json truncated":
        f = ckpt / "state.json"
        f.write_text(f.read_text()[:20])
    elif kind == "rng header garbage":
        (ckpt / "rng.safetensors").write_bytes(b"\xff" * 64)


def test_corrupt_newest_checkpoint_falls_back(faults, run, tiny_recipe):
    """Bug caught: a truncated newest checkpoint raised SafetensorError on resume and in eval
    instead of using the previous valid one."""
    from barrierflow.policies.native.module import load_native_policy
    from barrierflow.training.checkpoint import latest_checkpoint

    newest = run / "checkpoints" / "step_000004"
    pristine = {p.name: p.read_bytes() for p in newest.iterdir()}
    for kind in ["model truncated", "optimizer empty", "state.json truncated", "rng header garbage"]:
        for name, data in pristine.items():
            (newest / name).write_bytes(data)
        _corrupt(newest, kind)
        with pytest.warns(UserWarning, match="step_000004") as warned:
            found = latest_checkpoint(run)
        faults.record(f"newest checkpoint {kind}: falls back to step 2",
                      found is not None and found.name == "step_000002" and len(warned) == 1)
        with pytest.warns(UserWarning, match="skipping damaged checkpoint"):
            load_native_policy(run)  # what eval loads
        faults.record(f"newest checkpoint {kind}: the policy loads", True)
    with pytest.warns(UserWarning, match="step_000004"):
        assert _fit(tiny_recipe, run, "--resume", "--set", "train.steps=5") == 0
    summary = json.loads((run / "summary.json").read_text())
    faults.record("--resume past a corrupt newest checkpoint resumes from the previous one",
                  summary["resumed_from"].endswith("step_000002") and summary["steps"] == 5)
    for ckpt in (run / "checkpoints").iterdir():
        (ckpt / "model.safetensors").write_bytes(b"")
    with pytest.warns(UserWarning):
        faults.cli_error("--resume when every checkpoint is damaged",
                         ["fit", str(tiny_recipe), "--out", str(run), "--resume"], "every checkpoint is damaged")


def test_checkpoint_files_share_the_json_mode(faults, run):
    """Bug caught: safetensors files were written 0600 next to 0644 JSON."""
    ckpt = run / "checkpoints" / "step_000004"
    modes = {p.name: stat.S_IMODE(p.stat().st_mode) for p in ckpt.iterdir()}
    faults.record("checkpoint files share one mode", len(set(modes.values())) == 1, detail=str(modes))


def test_bad_recipes_and_outputs(faults, tmp_path, tiny_recipe, run):
    """Bug caught: malformed YAML, a truncated config.json and an impossible --out gave raw
    tracebacks, --out only after the data was loaded."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\ntrain: {steps: 3\n")
    faults.cli_error("recipe with malformed YAML", ["fit", str(bad)], str(bad), "YAML")
    faults.cli_error("--set value with malformed YAML", ["fit", str(tiny_recipe), "--set", "train.steps=[1,"],
                     "--set", "train.steps")
    faults.cli_error("--set without '='", ["fit", str(tiny_recipe), "--set", "train.steps"], "key=value")
    faults.cli_error("--set with an empty key part", ["fit", str(tiny_recipe), "--set", "train..steps=3"], "empty key")
    faults.cli_error("recipe whose top level is a list", ["fit", str(_write(tmp_path / "l.yaml", "- 1\n"))], "mapping")
    faults.cli_error("batch_size 2.5", ["fit", str(tiny_recipe), "--set", "train.batch_size=2.5"], "train.batch_size")
    faults.cli_error("batch_size true", ["fit", str(tiny_recipe), "--set", "train.batch_size=true"], "train.batch_size")
    blocker = _write(tmp_path / "blocker", "")
    faults.cli_error("--out below a file", ["fit", str(tiny_recipe), "--out", str(blocker / "run")], "--out")
    faults.cli_error("--out is a file", ["fit", str(tiny_recipe), "--out", str(blocker)], "--out", "not a directory")
    cfg = run / "config.json"
    cfg.write_text(cfg.read_text()[:30])
    faults.cli_error("--resume with a truncated config.json", ["fit", str(tiny_recipe), "--out", str(run), "--resume"],
                     "config.json", "not valid JSON")
    home = tmp_path / "home"
    (home / "thesis").mkdir(parents=True)
    (home / "thesis" / "draft.tex").write_text("keep me")
    faults.cli_error("fit --overwrite of a directory that is not a run",
                     ["fit", str(tiny_recipe), "--out", str(home), "--overwrite"], "not a `barrierflow fit` run")
    faults.record("fit --overwrite kept the non-run directory", (home / "thesis" / "draft.tex").is_file())
    faults.cli_error("collect --overwrite of a directory that is not a dataset",
                     ["collect", "so101_pick_place", "--out", str(home), "--overwrite", "--episodes", "1"],
                     "no LeRobot dataset")
    faults.record("collect --overwrite kept the non-dataset directory", (home / "thesis" / "draft.tex").is_file())
    faults.cli_error("--resume and --overwrite together",
                     ["fit", str(tiny_recipe), "--out", str(run), "--resume", "--overwrite"], "exclude")
    if os.geteuid() != 0:  # root ignores permission bits
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        faults.cli_error("--out in a read-only directory", ["fit", str(tiny_recipe), "--out", str(ro / "r")],
                         "writable")


def _write(path, text):
    path.write_text(text)
    return path
