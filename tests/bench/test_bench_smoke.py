"""Fast smoke test of the sampler/safety benchmarks and the demo through the CLI."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from barrierflow.cli.main import main


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict:
    assert main(argv) == 0
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def test_bench_sampler_schema(capsys: pytest.CaptureFixture[str]) -> None:
    """Rows carry the issue-2 keys; mode none has ratio 1.0 and no QP time."""
    out = _json(capsys, ["bench", "sampler", "--json", "--nets", "tiny", "--batches", "1", "--repeats", "1",
                         "--recipes", "so101_pick_place", "--recipe-chunks", "2"])
    rows = out["rows"]
    assert {r["mode"] for r in rows} == {"none", "cbf_closed", "cbf_qp"}
    for r in rows:
        assert {"batch", "mode", "net", "ms_per_sample", "ratio_to_unfiltered", "qp_ms_per_active_step"} <= set(r)
        assert r["net"] == "tiny" and r["batch"] == 1
    none = next(r for r in rows if r["mode"] == "none")
    assert none["ratio_to_unfiltered"] == 1.0 and none["qp_ms_per_active_step"] is None
    qp = next(r for r in rows if r["mode"] == "cbf_qp")
    assert qp["ms_per_sample"] > 0 and qp["qp_ms_per_active_step"] > 0
    assert out["net_params"]["tiny"] > 0
    recipe = {r["chunks"]: r for r in out["recipe_rows"]}
    assert set(recipe) == {"risky", "calm"} and all(r["recipe"] == "so101_pick_place" for r in recipe.values())
    risky = recipe["risky"]
    assert set(risky["breakdown_ms_mean"]) == {"kinematics", "qp", "python_and_tensor_overhead", "outside_on_velocity"}
    assert risky["breakdown_ms_mean"]["kinematics"] > 0 and sum(risky["cuts_per_active_step"].values()) == 2 * 5


def test_bench_sampler_cuda_is_refused_clearly_without_cuda(capsys: pytest.CaptureFixture[str]) -> None:
    import torch

    if torch.cuda.is_available():
        pytest.skip("CUDA is available here: the refusal cannot be exercised")
    assert main(["bench", "sampler", "--json", "--device", "cuda", "--recipes"]) != 0
    assert "--device='cuda': CUDA is not available" in capsys.readouterr().err


def test_bench_safety_schema(capsys: pytest.CaptureFixture[str]) -> None:
    """Rows carry the issue-5 keys; the discrete condition is safe on the concentrated wall flow."""
    out = _json(capsys, ["bench", "safety", "--json", "--batch", "4", "--steps", "5", "--flows", "concentrated_wall"])
    rows = out["rows"]
    assert {r["condition"] for r in rows} == {"continuous", "discrete"}
    for r in rows:
        keys = {"condition", "steps", "safe_fraction", "mean_displacement", "ms_per_sample", "flow", "barrier",
                "max_step_ratio", "second_diff_ratio"}
        assert keys <= set(r)
        assert 0.0 <= r["safe_fraction"] <= 1.0 and r["mean_displacement"] >= 0 and r["steps"] == 5
    discrete = next(r for r in rows if r["condition"] == "discrete")
    assert discrete["safe_fraction"] == 1.0 and discrete["max_step_ratio"] <= 1.5


def test_demo_writes_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The demo prints its table (CBF-FM 100 % safe, the unfiltered flow not) and saves the two-panel PNG at
    11 × 4.8 in, 130 dpi: red unsafe chunks in the unfiltered (left) panel, blue safe ones only in the CBF-FM
    (right) panel (fails for a blank or truncated figure, swapped panels, or a table that disagrees)."""
    from png_checks import ink, read_png

    assert main(["demo", "--out", str(tmp_path), "--batch", "8"]) == 0
    text = capsys.readouterr().out
    rows = {ln.split()[0]: ln.split()[1:] for ln in text.splitlines() if ln.startswith(("unfiltered", "cbf_fm"))}
    assert rows["cbf_fm"][0] == "100.0%" and float(rows["cbf_fm"][1]) >= 0
    assert float(rows["unfiltered"][0].rstrip("%")) < 100 and float(rows["unfiltered"][1]) < 0
    rgb = read_png(tmp_path / "safe_sampling.png", (1430, 624))
    left, right = rgb[:, : rgb.shape[1] // 2], rgb[:, rgb.shape[1] // 2 :]
    assert ink(right, "blue") > 5e-3 and ink(left, "blue") < 1e-4  # safe CBF-FM chunks right only
    assert ink(left, "red") > 1.3 * ink(right, "red")  # unsafe chunks over the (shared) red obstacles, left


def test_bench_train_frames_fits_the_recipe_on_camera_data(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`bench train --frames` writes the camera dataset once, fits the SO-101 recipe's image
    policy on it in a child process and reports memory, time to the first step and samples/s."""
    argv = ["bench", "train", "--json", "--frames", "60", "--fit-steps", "3", "--batch-size", "4",
            "--data", str(tmp_path)]
    out = _json(capsys, argv)
    (row,) = out["fit"]
    assert row["frames"] == 60 and row["data"] == "stream" and out["steps"] == 3
    assert 0 < row["peak_pss_mib"] <= row["peak_rss_mib"] and row["first_step_s"] > 0 and row["samples_per_s"] > 0
    assert (tmp_path / "so101_cameras_60" / "meta" / "info.json").is_file()
    assert main(["bench", "train", "--frames", "0"]) != 0
    assert "--frames=[0]: must be >= 1" in capsys.readouterr().err


def test_bench_sampler_recipe_set_changes_the_recipes_filter(capsys: pytest.CaptureFixture[str]) -> None:
    """`--recipe-set` reaches the recipe rows' filter: the QArm recipe with its documented from-state box."""
    from barrierflow.bench.recipe_filter import make_chunks

    box = "{type: velocity_box, vmin: [-7, -7, -7, -7, -30], vmax: [7, 7, 7, 7, 30], dt: 0.0333333, from_state: true}"
    terms = f"safety.terms=[{{type: smoothing, weight: 30.0, dt: 0.0333333, anchor: false}}, {box}]"
    cb, _, _ = make_chunks("qarm_table_cleanup", 1, overrides=[terms])
    assert cb.box is not None and cb.box.from_state and cb.qp.vmax.tolist() == [7, 7, 7, 7, 30]
    out = _json(capsys, ["bench", "sampler", "--json", "--nets", "tiny", "--batches", "1", "--repeats", "1",
                         "--recipes", "qarm_table_cleanup", "--recipe-chunks", "1", "--recipe-set", terms])
    assert {r["chunks"] for r in out["recipe_rows"]} == {"risky", "calm"}
    assert all(r["qp_ms_per_active_step"] > 0 for r in out["recipe_rows"])


def test_bench_sim_renders_a_state_only_recipes_scene_cameras(capsys: pytest.CaptureFixture[str]) -> None:
    """Bug caught: every shipped recipe is state-only (env.cameras: []); the render rows indexed its first camera."""
    out = _json(capsys, ["bench", "sim", "--json", "--episodes", "1", "--image-episodes", "1",
                         "--recipes", "qarm_table_cleanup"])
    row = out["qarm_table_cleanup"]
    assert row["recipe_cameras"] == [] and row["cameras"] == ["front", "wrist"]
    assert row["render_frames_per_s"] > 0 and row["expert"]["episodes"] == 1


def test_bench_sim_refuses_a_scene_it_cannot_measure_by_name(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "sim", "--json", "--recipes", "maze2d"]) != 0
    assert "--recipes maze2d: env.task='maze2d' is not an arm scene" in capsys.readouterr().err
