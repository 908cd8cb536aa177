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
    """The demo prints its table (CBF-FM 100 % safe, the unfiltered flow not; the mean shift explained under it)
    and saves the two-panel PNG at 11 × 4.8 in, 130 dpi: red unsafe chunks in the unfiltered (left) panel only,
    blue safe ones in the CBF-FM (right) panel only, grey obstacles (fails for a blank or truncated figure, swapped
    panels, obstacles drawn in a chunk colour, or a table that disagrees)."""
    from png_checks import ink, read_png

    assert main(["demo", "--out", str(tmp_path), "--batch", "8"]) == 0
    text = capsys.readouterr().out
    rows = {ln.split()[0]: ln.split()[1:] for ln in text.splitlines() if ln.startswith(("unfiltered", "cbf_fm"))}
    assert rows["cbf_fm"][0] == "100.0%" and float(rows["cbf_fm"][1]) >= 0 and float(rows["cbf_fm"][2]) > 0
    assert rows["unfiltered"][0] == "0.0%" and float(rows["unfiltered"][1]) < 0
    assert "mean shift" in text.splitlines()[1] and any(ln.startswith("mean shift: ") for ln in text.splitlines())
    rgb = read_png(tmp_path / "safe_sampling.png", (1430, 624))
    left, right = rgb[:, : rgb.shape[1] // 2], rgb[:, rgb.shape[1] // 2 :]
    assert ink(right, "blue") > 5e-3 and ink(left, "blue") < 1e-3  # safe chunks (and the legend's line) right
    assert ink(left, "red") > 5e-3 and ink(right, "red") < 1e-3  # unsafe chunks left, nothing red under them


def test_demo_axes_hold_every_chunk_and_the_obstacles() -> None:
    """The plot's limits contain every waypoint of both panels, the sphere and the wall's edge, with a margin."""
    from barrierflow.cli.demo import SPHERE_C, SPHERE_R, WALL_Y, plot_bounds, simulate

    result = simulate(batch=8, steps=10, seed=0)
    (x0, x1), (y0, y1) = plot_bounds(result)
    for name in ("unfiltered", "cbf_fm"):
        x, y = result[name]["chunk"][..., 0], result[name]["chunk"][..., 1]
        assert x0 < x.min() and x.max() < x1 and y0 < y.min() and y.max() < y1
    assert x0 < SPHERE_C[0] - SPHERE_R and SPHERE_C[0] + SPHERE_R < x1 and y0 < SPHERE_C[1] - SPHERE_R
    assert y1 > WALL_Y


def test_demo_steps_below_the_minimum_leave_the_filter_idle() -> None:
    """Why ``--steps`` must be >= MIN_STEPS: with one step fewer CBF-FM never acts (chunks as unfiltered, unsafe);
    with MIN_STEPS it makes every chunk safe."""
    from barrierflow.cli.demo import MIN_STEPS, simulate

    idle = simulate(batch=4, steps=MIN_STEPS - 1, seed=0)
    assert idle["cbf_fm"]["mean_shift"] == 0.0 and (idle["cbf_fm"]["min_h"] < 0).any()
    acting = simulate(batch=4, steps=MIN_STEPS, seed=0)
    assert (acting["unfiltered"]["min_h"] < 0).any() and (acting["cbf_fm"]["min_h"] >= 0).all()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        (["--steps", "0"], "--steps=0: expected >= 2: CBF-FM corrects only the Euler steps that start at τ >= τ_s"),
        (["--steps", "1"], "--steps=1: expected >= 2"),
        (["--batch", "0"], "--batch=0: expected >= 1"),
    ],
)
def test_demo_refuses_bad_options_naming_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], options: list[str], message: str
) -> None:
    """The demo's own options are checked before sampling: the error names the option, not a CBF-FM parameter
    derived from it, and nothing is written."""
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), *options]) == 2
    err = capsys.readouterr().err
    assert message in err and "alpha" not in err
    assert not out.exists()


def test_demo_refuses_an_out_that_is_a_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``--out`` naming a file (or a folder under one) is refused with an error, not a traceback; the file is
    kept."""
    file = tmp_path / "notes.txt"
    file.write_text("keep")
    assert main(["demo", "--out", str(file), "--batch", "1"]) == 2
    assert f"--out {file}: a file, expected a folder" in capsys.readouterr().err
    assert main(["demo", "--out", str(file / "sub"), "--batch", "1"]) == 2
    assert f"--out {file / 'sub'}: cannot create the folder" in capsys.readouterr().err
    assert file.read_text() == "keep"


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
