"""``barrierflow collect``: a LeRobotDataset v3 that LeRobot's own loader reads back offline."""

from __future__ import annotations

import os
import signal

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
    assert "overwrite" in capsys.readouterr().err
    assert (full / "x").read_text() == "keep me"

    args = ["collect", "so101_pick_place", "--episodes", "1", "--out", str(tmp_path / "a")]
    assert main([*args, "--set", "env.task=stack_cups"]) == 2
    assert "known tasks" in capsys.readouterr().err
    assert main([*args, "--set", "env.robot=ur5"]) == 2
    assert "known robots" in capsys.readouterr().err
    assert main([*args, "--set", "env.robot=qarm"]) == 2
    assert "uses robot 'so101'" in capsys.readouterr().err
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
