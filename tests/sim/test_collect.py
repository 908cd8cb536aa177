"""``barrierflow collect``: a LeRobotDataset v3 that LeRobot's own loader reads back offline."""

from __future__ import annotations

import json
import os
import signal
import threading

import numpy as np
import pytest

from barrierflow.cli.common import first_ctrl_c_stops
from barrierflow.cli.main import main
from barrierflow.config import load_recipe
from barrierflow.sim.collect import collect, make_env

SMALL = ["env.image_size=[24, 24]", "dataset.image_writer_threads=0"]


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("barrierflow/so101_pick_place", root=root)


@pytest.fixture(autouse=True)
def _offline(monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_DATASETS_OFFLINE", "1")


def test_collect_and_load_back(tmp_path) -> None:
    out = tmp_path / "ds"
    recipe = load_recipe("so101_pick_place", [*SMALL, "env.cameras=[front]"])  # the recipe itself has none
    res = collect(recipe, out, episodes=2)
    assert res.new_episodes == 2 and not res.interrupted
    ds = _load(out)
    assert ds.num_episodes == 2 and ds.num_frames == res.frames
    assert ds.fps == 30
    item = ds[0]
    assert item["observation.images.front"].shape == (3, 24, 24)
    assert item["observation.environment_state"].shape == (17,)
    assert ds.features["action"]["names"][-1] == "gripper.pos"
    # the first frame's state is the env's rest pose in degrees / 0..100, and the stored
    # episode replays: same seed, same first observation and environment state
    env = make_env(recipe, cameras=())
    obs, _ = env.reset(seed=recipe.dataset.seed)
    np.testing.assert_allclose(item["observation.state"].numpy(), obs["agent_pos"], atol=1e-5)
    np.testing.assert_allclose(
        item["observation.environment_state"].numpy(), obs["environment_state"], atol=1e-6
    )
    assert item["task"] == env.unwrapped.task
    # actions are joint targets in the same units as the state
    acts = np.stack([ds[i]["action"].numpy() for i in range(len(ds))])
    assert acts[:, -1].min() >= 0 and acts[:, -1].max() <= 100


def test_interrupt_keeps_a_valid_dataset_and_resume_continues(tmp_path) -> None:
    out = tmp_path / "ds"
    recipe = load_recipe("so101_pick_place", [*SMALL, "env.cameras=[front]"])

    def ctrl_c(progress) -> None:
        if progress.episodes == 1:
            signal.raise_signal(signal.SIGINT)  # what a user's Ctrl-C delivers

    with first_ctrl_c_stops() as stop:  # the handler `barrierflow collect` installs
        res = collect(recipe, out, episodes=3, stop=stop, on_episode=ctrl_c)
    assert res.interrupted and res.episodes == 1
    assert _load(out).num_episodes == 1
    with pytest.raises(ValueError, match="not empty"):
        collect(recipe, out, episodes=3)
    res = collect(recipe, out, episodes=2, resume=True)
    assert res.new_episodes == 1 and res.episodes == 2
    ds = _load(out)
    assert ds.num_episodes == 2
    # the resumed episode used the next seed, not a repeat of the first one
    s0 = ds[0]["observation.environment_state"].numpy()
    last = ds.meta.episodes[1]["dataset_from_index"]
    s1 = ds[int(last)]["observation.environment_state"].numpy()
    assert not np.allclose(s0, s1)


def test_cli_errors(tmp_path, capsys) -> None:
    full = tmp_path / "full"
    full.mkdir()
    (full / "x").write_text("keep me")
    assert main(["collect", "so101_pick_place", "--episodes", "1", "--out", str(full)]) == 2
    err = capsys.readouterr().err
    assert "pass --overwrite" in err and "or --resume" in err
    assert err.count("\n") == 1  # refused before the progress bar
    assert (full / "x").read_text() == "keep me"

    args = ["collect", "so101_pick_place", "--episodes", "1", "--out", str(tmp_path / "a")]
    assert main([*args, "--set", "env.task=stack_cups"]) == 2
    assert "known tasks" in capsys.readouterr().err
    assert main([*args, "--set", "env.robot=ur5"]) == 2
    assert "known robots" in capsys.readouterr().err
    assert main([*args, "--set", "env.robot=qarm"]) == 2
    assert "uses robot 'so101'" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()

    assert main([*args, "--episodes", "0"]) == 2
    assert capsys.readouterr().err == "error: --episodes=0: expected at least 1\n"  # no progress bar first
    assert main([*args, "--set", "dataset.seed=-1"]) == 2
    assert "error: dataset.seed=-1: expected an integer >= 0" in capsys.readouterr().err
    assert not (tmp_path / "a").exists()

    blocker = tmp_path / "file"
    blocker.write_text("")
    bad = ["collect", "so101_pick_place", "--episodes", "1", "--out", str(blocker / "ds")]
    assert main(bad) == 2
    assert "not a writable directory" in capsys.readouterr().err
    if os.geteuid() != 0:  # root ignores permission bits
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        assert main(["collect", "so101_pick_place", "--out", str(ro / "ds")]) == 2
        assert "writable" in capsys.readouterr().err


def test_a_new_dataset_that_fails_before_its_first_episode_is_removed(tmp_path, monkeypatch) -> None:
    """Bug caught: a collect refused at its first rollout left ``--out`` behind holding only ``meta/info.json``
    and ``meta/barrierflow_collect.json``; an empty folder the user made is kept."""
    from barrierflow.sim import collect as collect_mod

    def broken_rollout(*args, **kwargs):
        raise ValueError("rollout refused")

    monkeypatch.setattr(collect_mod, "run_episode_interruptible", broken_rollout)
    recipe = load_recipe("so101_pick_place", [*SMALL, "env.cameras=[]"])
    made = tmp_path / "made"
    made.mkdir()
    for out in (tmp_path / "new", made):
        with pytest.raises(ValueError, match="rollout refused"):
            collect(recipe, out, episodes=1)
    assert not (tmp_path / "new").exists() and list(made.iterdir()) == []


def test_an_overwrite_keeps_the_earlier_dataset_until_its_first_episode(tmp_path, monkeypatch) -> None:
    """Bug caught: ``--overwrite`` deleted the earlier dataset before the first new episode, so a collection that
    failed or was stopped there left nothing."""
    from barrierflow.sim import collect as collect_mod

    recipe = load_recipe("so101_pick_place", [*SMALL, "env.cameras=[]"])
    out = tmp_path / "ds"
    collect(recipe, out, episodes=1)
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    real = collect_mod.run_episode_interruptible

    def broken_rollout(*args, **kwargs):
        raise ValueError("rollout refused")

    monkeypatch.setattr(collect_mod, "run_episode_interruptible", broken_rollout)
    with pytest.raises(ValueError, match="rollout refused"):
        collect(recipe, out, episodes=2, overwrite=True)
    stop = threading.Event()
    stop.set()  # stopped before the first episode
    monkeypatch.setattr(collect_mod, "run_episode_interruptible", real)
    result = collect(recipe, out, episodes=2, overwrite=True, stop=stop)
    assert result.kept_previous and result.episodes == 1
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before
    assert collect(recipe, out, episodes=2, overwrite=True).new_episodes == 2  # a finished overwrite replaces it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]  # nothing set aside is left behind


def test_no_progress_is_quiet_and_a_complete_dataset_has_nothing_to_collect(tmp_path, capsys) -> None:
    """Bug caught: ``--no-progress`` still printed Hugging Face datasets' ``Map: …`` bars, and ``--resume`` of a
    dataset that already had enough episodes reported ``expert success 0%, 0.00 episodes/s`` though nothing ran."""
    import datasets.utils

    out = str(tmp_path / "ds")
    args = ["collect", "so101_pick_place", "--out", out, *[a for s in SMALL for a in ("--set", s)]]
    was_off = datasets.utils.are_progress_bars_disabled()
    assert main([*args, "--episodes", "1", "--set", "env.cameras=[front]", "--no-progress", "--json"]) == 0
    printed = capsys.readouterr()
    assert printed.err == "" and json.loads(printed.out)["new_episodes"] == 1
    assert datasets.utils.are_progress_bars_disabled() == was_off  # the setting is restored after

    assert main([*args, "--episodes", "1", "--set", "env.cameras=[front]", "--resume", "--no-progress"]) == 0
    assert capsys.readouterr().out == f"{out}: the dataset already has 1 ≥ 1 episodes: nothing to collect\n"
    assert main([*args, "--episodes", "1", "--set", "env.cameras=[front]", "--resume", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["new_episodes"] == summary["attempts"] == 0
    assert summary["expert_success_rate"] is summary["violation_rate"] is summary["episodes_per_s"] is None


def test_missing_gl_backend_names_what_to_install(monkeypatch) -> None:
    import mujoco

    from barrierflow.sim import gl

    def broken(*a, **k):
        raise mujoco.FatalError("gladLoadGL error")

    monkeypatch.setattr(mujoco, "Renderer", broken)
    env = make_env(load_recipe("qarm_table_cleanup"), cameras=())
    with pytest.raises(ValueError, match="libosmesa6") as err:
        gl.check_renderer(env.unwrapped.model)
    assert "MUJOCO_GL=egl" in str(err.value)
