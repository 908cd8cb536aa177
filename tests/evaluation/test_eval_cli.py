"""`barrierflow eval` end to end on a tiny random native policy (no collection, no training):
the JSON rows, the result files, K-independence and reruns, recipes with a shipped checkpoint,
bad input before any episode, interrupts, videos."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml
from eval_tiny_policy import FAST, make_run_dir
from png_checks import read_png

from barrierflow.cli.main import main
from barrierflow.config import load_recipe
from barrierflow.config.recipe import recipe_path
from barrierflow.evaluation.results import read_episodes
from barrierflow.evaluation.rollout import TIMING_FIELDS, policy_observation
from barrierflow.sim.collect import dataset_features, make_env

MODES = ["none", "cbf_fm", "e2e_cbf", "cbf_fm+e2e"]
ROW_KEYS = {
    "mode", "episodes", "safety", "safety_ci", "success", "success_ci", "safe_success", "mean_min_h",
    "ms_per_chunk_p50", "ms_per_chunk_p95", "max_tracking_error",
}


def sets(overrides: list[str]) -> list[str]:
    return [a for o in overrides for a in ("--set", o)]


def run_eval(source: Path | str, out: Path, *extra: str, overrides: list[str] = FAST) -> int:
    return main(["eval", str(source), "--out", str(out), "--no-progress", *extra, *sets(overrides)])


def deterministic(out: Path) -> list[dict]:
    """Per-episode records without wall-clock fields, in seed/mode order."""
    eps = sorted(read_episodes(out / "episodes.jsonl"), key=lambda e: (e.seed, e.mode))
    return [{k: v for k, v in e.to_dict().items() if k not in TIMING_FIELDS} for e in eps]


@pytest.fixture(scope="module")
def four_modes(tiny_run, tmp_path_factory):
    """One K=1 evaluation of 2 seeds under every mode: (out dir, printed JSON)."""
    out = tmp_path_factory.mktemp("four") / "eval"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert run_eval(tiny_run, out, "--episodes", "2", "--json", "--modes", *MODES) == 0
    return out, json.loads(buf.getvalue().strip().splitlines()[-1])


def test_json_rows_agree_with_the_episode_records(four_modes):
    out, printed = four_modes
    assert printed["recipe"] == "so101_pick_place"
    rows = printed["rows"]
    assert [r["mode"] for r in rows] == MODES
    episodes = read_episodes(out / "episodes.jsonl")
    assert len(episodes) == 8
    for row in rows:
        assert set(row) >= ROW_KEYS
        eps = [e for e in episodes if e.mode == row["mode"]]
        assert row["episodes"] == len(eps) == 2
        # safety is recomputed from the simulator's h traces, not from the stored flag
        assert row["safety"] == np.mean([min(e.h) >= 0 for e in eps])
        assert row["mean_min_h"] == pytest.approx(np.mean([min(e.h) for e in eps]))
        assert row["max_tracking_error"] == max(max(e.tracking_error) for e in eps)
        lo, hi = row["safety_ci"]
        assert 0 <= lo <= row["safety"] <= hi <= 1
        assert sum(s["episodes"] for s in row["by_scenario"].values()) == 2
        assert set(row["by_scenario"]) <= {"delayed", "distractor"}
        assert row["ms_per_chunk_p50"] <= row["ms_per_chunk_p95"]
        assert (row["filter_ms_per_chunk_p50"] > 0) == (row["mode"] != "none")
        assert all(e.steps == 16 and len(e.h) == 17 and len(e.tracking_error) == 16 for e in eps)
    saved = json.loads((out / "results.json").read_text())
    assert saved["complete"] and saved["rows"] == rows and len(saved["episodes"]) == 8
    # the plots: one bar group per mode (8.9 × 3.4 in at 120 dpi), one h/error column per mode (14.4 × 5.2 in at 110)
    read_png(out / "eval.png", (1068, 408))
    read_png(out / "traces.png", (1584, 572))


#: recipes/so101_pick_place.yaml safety.barriers: the keep-out sphere on the gripperframe site (metres)
ZONE_CENTER, ZONE_RADIUS = np.array([0.22, 0.0, 0.03]), 0.07
ARM_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll")


def test_episode_h_and_policy_observation_are_the_simulators(tiny_run, tmp_path, monkeypatch):
    """Recomputed from MuJoCo's own state at every step: the stored h trace is ‖p − c‖² − r² of the gripperframe
    site, the rows' safety and min h follow from it, and the policy's observation.state is the measured joints in
    LeRobot's units (arm degrees, gripper 0..100 over −0.1745..1.745 rad, assets/so101/README.md) and its
    environment_state the env's own. Fails for a wrong barrier, an h measured elsewhere than the simulator, or a
    wrong observation scale (e.g. radians)."""
    import barrierflow.evaluation.rollout as rollout
    import barrierflow.evaluation.runner as runner

    traces: dict[tuple[str, int], list[float]] = {}
    latest: dict[str, np.ndarray] = {}
    checked = {"n": 0}
    real_run, real_observation = runner.run_episodes, rollout.policy_observation

    def simulator_truth(env) -> None:
        model, data = env.unwrapped.model, env.unwrapped.data
        arm = np.rad2deg([data.qpos[model.joint(j).qposadr[0]] for j in ARM_JOINTS])
        grip = (data.qpos[model.joint("gripper").qposadr[0]] + 0.174533) / (1.74533 + 0.174533) * 100
        latest["state"] = np.concatenate([arm, [grip]])
        latest["env"] = env.unwrapped._obs()["environment_state"]
        tool = data.site("gripperframe").xpos
        return float(((tool - ZONE_CENTER) ** 2).sum() - ZONE_RADIUS**2)

    def watched(envs, policy, seeds, mode, *args, observers=None, **kwargs):
        (seed,), (observer,) = seeds, observers  # a batch of one
        trace = traces.setdefault((mode, seed), [])
        latest.clear()

        def observe(e) -> None:
            trace.append(simulator_truth(e))
            if observer is not None:
                observer(e)

        return real_run(envs, policy, seeds, mode, *args, observers=[observe], **kwargs)

    def checked_observation(obs, task):
        out = real_observation(obs, task)
        if not latest:  # the runner's preflight, before any episode
            return out
        assert out["observation.state"].shape == (1, 6)  # a batch of one, as LeRobot's preprocess_observation
        np.testing.assert_allclose(out["observation.state"].numpy()[0], latest["state"], rtol=1e-5, atol=1e-3)
        np.testing.assert_array_equal(out["observation.environment_state"].numpy()[0], latest["env"].astype(np.float32))
        checked["n"] += 1
        return out

    monkeypatch.setattr(runner, "run_episodes", watched)
    monkeypatch.setattr(rollout, "policy_observation", checked_observation)
    out = tmp_path / "eval"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert run_eval(tiny_run, out, "--episodes", "2", "--json", "--modes", "none", "cbf_fm") == 0
    rows = {r["mode"]: r for r in json.loads(buf.getvalue().strip().splitlines()[-1])["rows"]}
    assert checked["n"] >= 2 * 2 * 4  # every chunk of every episode: 16 steps / 4 actions per chunk
    for e in read_episodes(out / "episodes.jsonl"):
        np.testing.assert_allclose(e.h, traces[(e.mode, e.seed)], rtol=0, atol=1e-9)
    for mode, row in rows.items():
        mins = [min(t) for (m, _), t in traces.items() if m == mode]
        assert row["safety"] == np.mean([h >= 0 for h in mins])
        assert row["mean_min_h"] == pytest.approx(np.mean(mins), abs=1e-9)
    assert rows["none"]["safety"] < 1.0 and rows["none"]["mean_min_h"] < rows["cbf_fm"]["mean_min_h"]


def test_tracking_error_is_the_tool_distance_mujoco_measures():
    """Tool-frame tracking error = the distance between MuJoCo's tool site at the commanded and
    at the measured joints (an independent forward kinematics); joint error skips the gripper."""
    import mujoco

    from barrierflow.evaluation.rollout import tracking_errors
    from barrierflow.evaluation.worlds import arm_kinematics

    recipe = load_recipe("so101_pick_place", FAST)
    env = make_env(recipe).unwrapped
    rng = np.random.default_rng(0)
    low, high = env.action_space.low.astype(np.float64), env.action_space.high.astype(np.float64)
    commanded = rng.uniform(low, high, (5, 6))
    measured = np.clip(commanded + rng.normal(0, 3.0, (5, 6)), low, high)
    measured[:, 5] = commanded[:, 5] + 40.0  # a gripper held open by a cube

    data = mujoco.MjData(env.model)

    def tool(q: np.ndarray) -> np.ndarray:
        data.qpos[env._arm_qpos] = env.robot.to_ctrl(q, *env._grip_ctrl)[:-1]
        mujoco.mj_kinematics(env.model, data)
        return data.site(env.robot.tool_site).xpos.copy()

    tool_err, joint_err = tracking_errors(commanded, measured, arm_kinematics(recipe))
    expected = [np.linalg.norm(tool(c) - tool(m)) for c, m in zip(commanded, measured, strict=True)]
    assert tool_err == pytest.approx(expected, rel=1e-6, abs=1e-9)
    assert joint_err == pytest.approx(np.abs(commanded - measured)[:, :5].max())
    env.close()


def test_workers_and_reruns_give_identical_episodes(tiny_run, tmp_path):
    """K = 1 twice and K = 2: bit-identical per-episode results (executed actions included); the
    same for a batch of 2 under K = 1 and K = 2."""
    args = ("--episodes", "3", "--modes", "none", "cbf_fm+e2e")
    assert run_eval(tiny_run, tmp_path / "k1", *args) == 0
    assert run_eval(tiny_run, tmp_path / "k1_again", *args) == 0
    assert run_eval(tiny_run, tmp_path / "k2", *args, "--workers", "2") == 0
    first = deterministic(tmp_path / "k1")
    assert len(first) == 6 and len({e["actions_sha256"] for e in first}) > 1
    assert deterministic(tmp_path / "k1_again") == first
    assert deterministic(tmp_path / "k2") == first
    assert run_eval(tiny_run, tmp_path / "b2", *args, "--batch", "2") == 0
    assert run_eval(tiny_run, tmp_path / "b2k2", *args, "--batch", "2", "--workers", "2") == 0
    assert len(deterministic(tmp_path / "b2")) == 6
    assert deterministic(tmp_path / "b2k2") == deterministic(tmp_path / "b2")


def test_a_seed_gives_the_same_episode_in_a_batch_and_alone(tiny_run, tmp_path):
    """Batch 3 against batch 1 on the same seeds: each episode draws its noise from its own seed, so
    outcome, steps and chunks are the same, and the simulator's h trace agrees up to the float32
    rounding of the policy's batched matrix products (measured: ≤ 3e-8 here)."""
    args = ("--episodes", "3", "--modes", "none", "cbf_fm+e2e")
    assert run_eval(tiny_run, tmp_path / "b1", *args) == 0
    assert run_eval(tiny_run, tmp_path / "b3", *args, "--batch", "3") == 0
    alone, batched = deterministic(tmp_path / "b1"), deterministic(tmp_path / "b3")
    assert [(e["mode"], e["seed"]) for e in batched] == [(e["mode"], e["seed"]) for e in alone]
    for a, b in zip(alone, batched, strict=True):
        for key in ("success", "safe", "steps", "chunks", "scenario"):
            assert a[key] == b[key], (a["mode"], a["seed"], key)
        assert b["min_h"] == pytest.approx(a["min_h"], abs=1e-6)
        np.testing.assert_allclose(b["h"], a["h"], rtol=0, atol=1e-6)
        np.testing.assert_allclose(b["tracking_error"], a["tracking_error"], rtol=0, atol=1e-6)
    assert json.loads((tmp_path / "b3" / "results.json").read_text())["batch"] == 3


def test_wilson_interval_matches_scipy():
    from scipy.stats import binomtest

    from barrierflow.evaluation import wilson_interval

    for k, n in [(0, 1), (0, 10), (3, 10), (10, 10), (37, 50), (50, 50), (1, 200)]:
        ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert wilson_interval(k, n) == pytest.approx((ref.low, ref.high), abs=1e-12)
    # hand-derived: 0 of n has upper bound z²/(n + z²)
    assert wilson_interval(0, 10)[1] == pytest.approx(1.959964**2 / (10 + 1.959964**2), rel=1e-6)
    with pytest.raises(ValueError, match="n=0"):
        wilson_interval(0, 0)


def test_paired_success_counts_discordant_seeds_and_matches_scipy():
    """paired_success pairs the modes seed by seed (a seed one mode lacks is left out) and its p-value is the exact
    two-sided binomial test of the discordant episodes (scipy's binomtest, p = 1/2)."""
    from scipy.stats import binomtest

    from barrierflow.evaluation.rollout import EpisodeResult
    from barrierflow.evaluation.stats import paired_success, sign_test, summarize

    def episode(seed, mode, success):
        return EpisodeResult(seed, mode, "delayed", success, 0.0, 1, 1, [0.0, 0.0], [0.0], 0.0, "")

    rng = np.random.default_rng(0)
    a, b = rng.random(60) < 0.8, rng.random(60) < 0.6
    results = [episode(1000 + i, "none", bool(a[i])) for i in range(60)]
    results += [episode(1000 + i, "cbf_fm", bool(b[i])) for i in range(59)]  # seed 1059 missing
    paired = paired_success(results)
    only_none = int((a[:59] & ~b[:59]).sum())
    only_cbf = int((b[:59] & ~a[:59]).sum())
    assert paired["none"]["cbf_fm"] == {"seeds": 59, "only_this": only_none, "only_other": only_cbf,
                                        "p_value": pytest.approx(binomtest(only_none, only_none + only_cbf).pvalue)}
    assert paired["cbf_fm"]["none"]["only_this"] == only_cbf
    assert summarize(results)[1]["paired_success"] == paired["cbf_fm"]
    for k, j in [(0, 0), (0, 1), (3, 9), (22, 11), (38, 32), (100, 0)]:
        assert sign_test(k, j) == pytest.approx(1.0 if k + j == 0 else binomtest(k, k + j).pvalue, abs=1e-12)
    with pytest.raises(ValueError, match="only_a"):
        sign_test(-1, 2)


def _recipe_copy(tmp_path: Path, name: str, checkpoint: Path | None) -> Path:
    """A project folder with ``recipes/<recipe>.yaml`` (optionally pointing eval.checkpoint)."""
    data = yaml.safe_load(recipe_path(name).read_text())
    if checkpoint is not None:
        data["eval"] = {"checkpoint": str(checkpoint), "episodes": 1, "modes": ["none", "cbf_fm"]}
    path = tmp_path / "project" / "recipes" / f"{name}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data))
    return path


def test_recipe_in_place_of_a_run_directory(tiny_run, tmp_path, capsys, monkeypatch):
    # eval.checkpoint in the recipe
    recipe = _recipe_copy(tmp_path / "a", "so101_pick_place", tiny_run)
    assert run_eval(recipe, tmp_path / "a" / "out", "--json") == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])["rows"]
    assert [(r["mode"], r["episodes"]) for r in rows] == [("none", 1), ("cbf_fm", 1)]
    # the conventional checkpoints/<recipe name>/ next to recipes/
    recipe = _recipe_copy(tmp_path / "b", "so101_pick_place", None)
    monkeypatch.chdir(tmp_path)  # the repository's own shipped checkpoints/ must not be found first
    shutil.copytree(tiny_run, recipe.parents[1] / "checkpoints" / "so101_pick_place")
    assert run_eval(recipe, tmp_path / "b" / "out", "--episodes", "1", "--modes", "none") == 0
    assert len(read_episodes(tmp_path / "b" / "out" / "episodes.jsonl")) == 1
    table = capsys.readouterr().out
    assert "so101_pick_place: 1 episodes per mode, seeds 1000..1000" in table
    assert table.splitlines()[2].startswith("none ")


def test_missing_shipped_checkpoint_is_a_clear_error(tmp_path, capsys):
    recipe = _recipe_copy(tmp_path, "so101_pick_place", tmp_path / "nowhere")
    assert run_eval(recipe, tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert "no checkpoint for eval.checkpoint" in err and "nowhere" in err and "barrierflow fit" in err
    assert not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def camera_run(tmp_path_factory):
    """A checkpoint whose policy needs the front camera."""
    return make_run_dir(tmp_path_factory.mktemp("cam") / "run", [*FAST[1:], "env.cameras=[front]"])


@pytest.mark.parametrize(
    ("extra", "overrides", "message"),
    [
        ((), [*FAST, "policy.chunk_size=5"], "policy.chunk_size=5, but the checkpoint's chunks have 4 actions"),
        (("--modes", "none", "cbf"), FAST, "--modes: unknown mode 'cbf'"),
        ((), [*FAST, "safety.barriers=[{type: sphere, center: [0.2, 0, 0.03], radius: 0.05, frame: elbow}]"],
         "safety.barriers[0].frame='elbow': robot 'so101' has no such frame"),
        ((), [*FAST, "safety.barriers=[{type: sphere, center: [0.2, 0, 0.03], radius: 0.05, frame: 3}]"],
         "safety.barriers[0].frame=3: expected a frame's name (a string)"),
        (("--workers", "0"), FAST, "--workers=0"),
        (("--batch", "0"), FAST, "--batch=0: expected at least 1"),
        (("--video", "5"), FAST, "--video 5: not an evaluated seed"),
        (("--seed", "-5"), FAST, "--seed=-5: expected a seed >= 0"),
        ((), [*FAST, "policy.d_model=64"], "--set policy.d_model=64: no effect on a trained checkpoint, whose policy "
         "has d_model=16"),
        (("--lerobot-dir", "/nonexistent_pi0"), FAST, "--lerobot-dir '/nonexistent_pi0': policy.type='native' loads "
         "its run's own checkpoint"),
    ],
    ids=["chunk_size", "mode", "barrier_frame", "barrier_frame_type", "workers", "batch", "video_seed", "seed",
         "architecture", "lerobot_dir"],
)
def test_bad_input_fails_before_any_episode(tiny_run, tmp_path, capsys, extra, overrides, message):
    assert run_eval(tiny_run, tmp_path / "out", *extra, overrides=overrides) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_an_earlier_evaluation_is_kept_unless_overwritten(tiny_run, tmp_path, capsys):
    args = ("--episodes", "1", "--modes", "none")
    assert run_eval(tiny_run, tmp_path / "out", *args) == 0
    before = (tmp_path / "out" / "episodes.jsonl").read_text()
    assert run_eval(tiny_run, tmp_path / "out", "--episodes", "2", "--modes", "none") == 2
    assert "holds an earlier evaluation (results.json, episodes.jsonl): continue it with --resume" in (
        capsys.readouterr().err)
    assert (tmp_path / "out" / "episodes.jsonl").read_text() == before
    (tmp_path / "out" / "videos").mkdir()
    (tmp_path / "out" / "videos" / "seed_1000.mp4").write_bytes(b"an earlier evaluation's video")
    (tmp_path / "out" / "notes.txt").write_text("the user's own")
    assert run_eval(tiny_run, tmp_path / "out", "--episodes", "2", "--modes", "none", "--overwrite") == 0
    assert len(read_episodes(tmp_path / "out" / "episodes.jsonl")) == 2
    assert not (tmp_path / "out" / "videos").exists() and (tmp_path / "out" / "notes.txt").is_file()
    assert run_eval(tiny_run, tmp_path / "out", *args, "--overwrite", "--resume") == 2
    assert "--resume and --overwrite exclude each other" in capsys.readouterr().err


def test_non_integer_batch_is_named(tiny_run, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        run_eval(tiny_run, tmp_path / "out", "--batch", "two")
    assert exit_.value.code == 2
    assert "argument --batch: invalid int value: 'two'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_checkpoint_for_another_robot_or_camera_set_is_refused(tiny_run, camera_run, tmp_path, capsys):
    qarm = _recipe_copy(tmp_path, "qarm_table_cleanup", tiny_run)
    tiny = ["env.cameras=[]", "policy.chunk_size=4", "policy.n_action_steps=4"]
    assert run_eval(qarm, tmp_path / "out", overrides=tiny) == 2
    err = capsys.readouterr().err
    assert "env.robot='qarm', but the checkpoint was trained on 'so101'" in err
    assert "the checkpoint's policy outputs 6 values, robot 'qarm' takes 5" in err
    assert run_eval(camera_run, tmp_path / "out", overrides=FAST) == 2
    assert "the checkpoint needs cameras ['front']" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("batch", "kept"),
    [("1", [("none", 1000), ("cbf_fm", 1000)]), ("2", [("none", 1000), ("none", 1001)])],
    ids=["unbatched", "batch2"],
)
def test_interrupt_keeps_finished_episodes(tiny_run, tmp_path, monkeypatch, four_modes, batch, kept):
    """Ctrl-C before the third episode ends: both files are valid and hold the first two episodes,
    identical to the same episodes of an uninterrupted run (for a batch of 2: one batch finished)."""
    import barrierflow.evaluation.runner as runner

    finished = {"n": 0}
    real = runner.run_episodes

    def interrupted(*args, **kwargs):
        for result in real(*args, **kwargs):
            finished["n"] += 1
            if finished["n"] == 3:
                raise KeyboardInterrupt
            yield result

    if batch == "1":
        reference = four_modes[0]
    else:
        reference = tmp_path / "uninterrupted"
        assert run_eval(tiny_run, reference, "--episodes", "2", "--modes", *MODES, "--batch", batch) == 0
    monkeypatch.setattr(runner, "run_episodes", interrupted)
    out = tmp_path / "out"
    args = ("--episodes", "2", "--modes", *MODES, "--batch", batch)
    assert run_eval(tiny_run, out, *args) == 130
    saved = json.loads((out / "results.json").read_text())
    assert saved["complete"] is False and len(saved["episodes"]) == 2
    assert [(e["mode"], e["seed"]) for e in saved["episodes"]] == kept
    assert sum(r["episodes"] for r in saved["rows"]) == 2
    full = {(e["mode"], e["seed"]): e for e in deterministic(reference)}
    assert all(full[(e["mode"], e["seed"])] == e for e in deterministic(out))
    # a torn last line (a crash mid-write) is dropped; --resume runs only the missing episodes
    with (out / "episodes.jsonl").open("a") as f:
        f.write('{"seed": 1000, "mo')
    monkeypatch.setattr(runner, "run_episodes", real)
    assert run_eval(tiny_run, out, *args, "--resume") == 0
    assert json.loads((out / "results.json").read_text())["complete"] is True
    assert deterministic(out) == deterministic(reference)
    assert run_eval(tiny_run, out, "--episodes", "3", "--modes", *MODES, "--resume") == 2  # other seeds


def read_video(path: Path) -> list[np.ndarray]:
    import av

    with av.open(str(path)) as container:
        return [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]


def test_video_shows_the_modes_side_by_side(tiny_run, tmp_path):
    assert run_eval(tiny_run, tmp_path, "--episodes", "1", "--modes", "none", "cbf_fm", "--video", "1000") == 0
    frames = read_video(tmp_path / "videos" / "seed_1000.mp4")
    assert len(frames) == 17  # the reset frame and one per control step
    assert frames[0].shape == (240, 640, 3)
    assert not (tmp_path / ".frames").exists()
    # the two panels differ once the filter has acted (CBF-FM steers away from the zone)
    last = frames[-1].astype(int)
    assert np.abs(last[20:, :320] - last[20:, 320:]).mean() > 1.0


def test_batched_video_films_each_episode_in_its_own_env(tiny_run, tmp_path):
    """Seed 1001 plays in the second env of its batch: its video is its own episode, as unbatched."""
    args = ("--episodes", "2", "--modes", "none", "cbf_fm", "--video", "1001")
    assert run_eval(tiny_run, tmp_path / "b1", *args) == 0
    assert run_eval(tiny_run, tmp_path / "b2", *args, "--batch", "2") == 0
    alone, batched = (read_video(tmp_path / b / "videos" / "seed_1001.mp4") for b in ("b1", "b2"))
    assert len(batched) == len(alone) == 17
    assert max(np.abs(a.astype(int) - b.astype(int)).mean() for a, b in zip(alone, batched, strict=True)) < 0.5


def test_gif_panels_follow_each_episode_and_hold_its_last_frame(tmp_path):
    """Composition: one panel per episode in order; a shorter episode holds its last frame; a
    frame where h < 0 gets a red border."""
    from PIL import Image

    from barrierflow.evaluation.media import side_by_side_video
    from barrierflow.evaluation.rollout import EpisodeResult
    from barrierflow.evaluation.runner import save_frames

    def episode(mode: str, h: list[float]) -> EpisodeResult:
        return EpisodeResult(7, mode, "delayed", False, min(h), len(h) - 1, 1, h, [0.0] * (len(h) - 1), 0.0, "")

    short, long = episode("none", [0.1, -0.2]), episode("cbf_fm", [0.1, 0.1, 0.1, 0.1])
    grey = np.full((4, 240, 320, 3), 128, np.uint8)
    save_frames(tmp_path, "none", 7, grey[:2] // 2)
    save_frames(tmp_path, "cbf_fm", 7, grey)
    path = side_by_side_video(tmp_path, 7, [short, long], tmp_path / "v.gif", fps=10)
    with Image.open(path) as gif:
        assert gif.n_frames == 4 and gif.size == (640, 240)
        gif.seek(3)
        last = np.asarray(gif.convert("RGB")).astype(int)
    assert abs(last[120, 160] - 64).max() <= 2 and abs(last[120, 480] - 128).max() <= 2  # panel bodies
    assert last[120, 1, 0] > 180 and last[120, 1, 1] < 80  # red border: h < 0 on the held frame
    assert abs(last[120, 321] - 128).max() <= 2  # no border on the safe panel


def test_eval_observation_matches_the_dataset_features():
    """What the policy sees at eval time has the names, shapes and dtypes `barrierflow collect`
    declares to LeRobotDataset for training."""
    import torch

    recipe = load_recipe("so101_pick_place", ["env.image_size=[32,32]", "env.cameras=[front, wrist]"])
    env = make_env(recipe)
    obs, info = env.reset(seed=0)
    ours = policy_observation(obs, info["task"])
    features = dataset_features(env, environment_state=True, use_videos=False)
    env.close()
    assert set(ours) - {"task"} == set(features) - {"action"}
    for key, value in ours.items():
        if key == "task":
            assert value == info["task"]
            continue
        shape = features[key]["shape"]  # a batch of one in LeRobot's policy-input layout: images CHW in [0, 1]
        want = (1, shape[2], shape[0], shape[1]) if features[key]["dtype"] == "image" else (1, *shape)
        assert tuple(value.shape) == want and value.dtype == torch.float32, key
    image = obs["pixels"]["front"]
    assert torch.equal(ours["observation.images.front"][0], torch.as_tensor(image).permute(2, 0, 1).float() / 255)


def test_eval_rejects_a_non_run_directory(tmp_path, capsys):
    assert main(["eval", str(tmp_path)]) == 2
    assert "config.json" in capsys.readouterr().err


def test_truncated_run_config_is_named(tmp_path, capsys):
    """A truncated config.json gives one line naming the file, not a bare JSON error."""
    from barrierflow.cli.main import main

    (tmp_path / "config.json").write_text('{"name": "so101_pick_place", "env": {')
    assert main(["eval", str(tmp_path), "--modes", "none"]) == 2
    err = capsys.readouterr().err
    assert "config.json" in err and "not valid JSON" in err
