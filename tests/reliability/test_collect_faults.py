"""`collect` faults: ``kill -9`` of a collecting process, damage between runs, resuming with another recipe."""

from __future__ import annotations

import json
import random
import time

import lerobot.datasets.lerobot_dataset  # noqa: F401 - imported before the fork, not in the child
import numpy as np
import pyarrow.parquet as pq
import pytest
from faultlib import start_cli, tree_digest

import barrierflow.sim.experts
from barrierflow.cli.common import first_ctrl_c_stops
from barrierflow.config import load_recipe
from barrierflow.sim import collect as collect_mod
from barrierflow.sim.collect import collect
from barrierflow.training.lerobot_data import PROGRESS_FILE

#: no cameras: episodes of ~1 s, so a kill lands inside a rollout or inside a save
FAST = ["env.cameras=[]", "dataset.image_writer_threads=0"]


def _committed(root) -> int:
    try:
        return json.loads((root / PROGRESS_FILE).read_text())["commit"]["episodes"]
    except (OSError, ValueError, KeyError):
        return 0


def _episode_frames(root) -> dict[int, np.ndarray]:
    """``{episode: actions}`` read with pyarrow from the files of the last commit (the truth
    LeRobot's loader must agree with)."""
    files = json.loads((root / PROGRESS_FILE).read_text())["commit"]["files"]
    out: dict[int, list] = {}
    for rel in files:
        if rel.startswith("data/"):
            t = pq.read_table(root / rel, columns=["episode_index", "action"]).to_pydict()
            for ep, a in zip(t["episode_index"], t["action"], strict=True):
                out.setdefault(ep, []).append(a)
    return {k: np.asarray(v, dtype=np.float32) for k, v in out.items()}


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("barrierflow/so101_pick_place", root=root)


def test_kill_9_keeps_every_finished_episode(faults, tmp_path):
    """Bug caught: ``kill -9`` after 3 episodes lost all of them (no parquet footer, no
    meta/episodes) and --resume then tried the Hub (defect 1). The kill lands at a seeded
    random moment after the second commit: inside a rollout or inside a save."""
    out = tmp_path / "ds"
    proc = start_cli(["collect", "so101_pick_place", "--episodes", "8", "--out", str(out), "--no-progress",
                      *[a for s in FAST for a in ("--set", s)]])
    try:
        deadline = time.monotonic() + 240
        while _committed(out) < 2 and proc.is_alive() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(random.Random(13).uniform(0.0, 1.2))
        seen = _committed(out)
        proc.kill()  # SIGKILL: no handler, no finally
        proc.join()
    finally:
        if proc.is_alive():
            proc.kill()
    assert seen >= 2, f"child exit code {proc.exitcode}"
    truth = _episode_frames(out)
    faults.record("kill -9: the commit lists every episode finished before the kill", len(truth) >= seen,
                  lost_data=len(truth) < seen, detail=f"seen {seen}, committed {len(truth)}")

    recipe = load_recipe("so101_pick_place", FAST)
    res = collect(recipe, out, episodes=len(truth) + 1, resume=True)
    ds = _load(out)
    kept = all(
        np.allclose(np.stack([ds[i]["action"].numpy() for i in range(ds.meta.episodes[ep]["dataset_from_index"],
                                                                        ds.meta.episodes[ep]["dataset_to_index"])]),
                    actions)
        for ep, actions in truth.items()
    )
    faults.record("kill -9 then --resume: finished episodes intact, one more appended",
                  kept and ds.num_episodes == len(truth) + 1 and res.new_episodes == 1,
                  lost_data=not kept, detail=f"{ds.num_episodes} episodes after resume")


@pytest.fixture(scope="module")
def committed_ds(tmp_path_factory):
    """A 2-episode dataset collected in-process (pristine copy for the damage cases)."""
    root = tmp_path_factory.mktemp("collect") / "ds"
    collect(load_recipe("so101_pick_place", FAST), root, episodes=2)
    return root


def _copy(src, dst):
    import shutil

    shutil.copytree(src, dst)
    return dst


def _interrupted_save(root):
    """What a kill inside ``save_episode`` leaves: a third episode's data file without a
    footer, an episodes file cut short, info.json counting it and written half-way, stray
    image frames."""
    data = sorted((root / "data").rglob("*.parquet"))[-1]
    new = data.with_name("file-999.parquet")
    new.write_bytes(data.read_bytes()[: data.stat().st_size // 2])
    eps = sorted((root / "meta" / "episodes").rglob("*.parquet"))[-1]
    eps.with_name("file-999.parquet").write_bytes(eps.read_bytes()[:100])
    info_file = root / "meta" / "info.json"
    info = json.loads(info_file.read_text())
    info["total_episodes"] += 1
    info_file.write_text(json.dumps(info)[:-30])
    (root / "images" / "observation.images.front" / "episode-000002").mkdir(parents=True)


def test_interrupted_save_is_named_then_rolled_back(faults, committed_ds, tmp_path):
    """Bug caught: a kill inside a save left info.json counting an episode with no data; fit
    and --resume then failed reaching the Hub instead of naming the damage."""
    root = _copy(committed_ds, tmp_path / "ds")
    _interrupted_save(root)
    from barrierflow.training.lerobot_data import check_dataset

    faults.api_error("fit's dataset check on an interrupted save", lambda: check_dataset(root), str(root), "--resume")
    recipe = load_recipe("so101_pick_place", FAST)
    res = collect(recipe, root, episodes=3, resume=True)
    ds = _load(root)
    faults.record("--resume rolls back the interrupted save and continues",
                  res.new_episodes == 1 and ds.num_episodes == 3 and not (root / "images").exists()
                  and not list(root.rglob("file-999.parquet")))
    before = _episode_frames(committed_ds)
    kept = all(np.allclose(ds[int(ds.meta.episodes[ep]["dataset_from_index"])]["action"].numpy(), a[0])
               for ep, a in before.items())
    faults.record("rollback keeps the committed episodes", kept, lost_data=not kept)


def test_damage_to_committed_files_is_named(faults, committed_ds, tmp_path):
    """Bug caught: damage a commit cannot undo (a committed file truncated or deleted) must be
    named, not sent to the Hub or silently 'repaired'."""
    recipe = load_recipe("so101_pick_place", FAST)
    cases = {
        "committed data parquet truncated": lambda r: _truncate(sorted((r / "data").rglob("*.parquet"))[0]),
        "committed episodes parquet deleted": lambda r: next((r / "meta" / "episodes").rglob("*.parquet")).unlink(),
        "progress file truncated": lambda r: _truncate(r / PROGRESS_FILE),
    }
    for i, (name, damage) in enumerate(cases.items()):
        root = _copy(committed_ds, tmp_path / f"d{i}")
        damage(root)
        faults.api_error(f"--resume with {name}", lambda r=root: collect(recipe, r, episodes=3, resume=True), str(root))


def _truncate(f):
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def test_resume_with_another_recipe_refused_before_any_rollout(faults, committed_ds, tmp_path, monkeypatch):
    """Bug caught (issue 14): resume compared only feature keys — env.fps=15 appended a 15 fps
    episode to a 30 fps dataset; the QArm recipe or another image size failed only after a
    full episode and rewrote the progress so the next correct resume skipped a seed."""
    root = _copy(committed_ds, tmp_path / "ds")
    before = tree_digest(root)
    next_seed = json.loads((root / PROGRESS_FILE).read_text())["next_seed"]

    def no_rollout(*a, **k):
        raise AssertionError("an episode was rolled out before the mismatch was found")

    monkeypatch.setattr(collect_mod, "run_episode_interruptible", no_rollout)
    cases = [
        ("so101_pick_place", ["env.fps=15"], ["fps 30", "env.fps=15"]),
        ("qarm_table_cleanup", [], ["robot 'so101'", "recipe 'so101_pick_place'"]),
        ("so101_pick_place", ["env.cameras=[front]", "env.image_size=[24, 24]"], ["observation.images.front"]),
        ("so101_pick_place", ["dataset.environment_state=false"], ["observation.environment_state"]),
    ]
    for name, extra, names in cases:
        recipe = load_recipe(name, [*FAST, *extra])
        faults.api_error(f"--resume with {name} {extra}",
                         lambda r=recipe: collect(r, root, episodes=4, resume=True), *names)
    faults.record("refused resumes leave the dataset and its progress untouched", tree_digest(root) == before)
    monkeypatch.undo()
    res = collect(load_recipe("so101_pick_place", FAST), root, episodes=3, resume=True)
    last_seed = res.per_episode[-1]["seed"]
    faults.record("the next correct resume uses the next seed", last_seed == next_seed + res.attempts - 1,
                  detail=f"seed {last_seed}, expected from {next_seed}")


def test_ctrl_c_mid_episode_and_a_second_ctrl_c(faults, tmp_path, monkeypatch):
    """Bug caught (issue 14, untested): a Ctrl-C inside a rollout must drop only that episode
    and not consume its seed; a second Ctrl-C (KeyboardInterrupt) must not lose the episodes
    already committed."""
    import signal

    out = tmp_path / "ds"
    recipe = load_recipe("so101_pick_place", FAST)
    expert_act = barrierflow.sim.experts.Expert.act
    calls = {"armed": False, "n": 0}

    def act_then_ctrl_c(self):  # the SIGINT arrives at the 5th control step of the second rollout
        if calls["armed"]:
            calls["n"] += 1
            if calls["n"] == 5:
                signal.raise_signal(signal.SIGINT)
        return expert_act(self)

    def ctrl_c_during_next_rollout(progress) -> None:
        calls["armed"] = progress.episodes == 1

    monkeypatch.setattr(barrierflow.sim.experts.Expert, "act", act_then_ctrl_c)
    with first_ctrl_c_stops() as stop:  # the handler `barrierflow collect` installs
        res = collect(recipe, out, episodes=3, stop=stop, on_episode=ctrl_c_during_next_rollout)
    monkeypatch.setattr(barrierflow.sim.experts.Expert, "act", expert_act)
    seed = json.loads((out / PROGRESS_FILE).read_text())["next_seed"]
    faults.record("Ctrl-C mid-rollout: the finished episode stays, the interrupted one is dropped",
                  res.interrupted and _load(out).num_episodes == 1 and seed == res.per_episode[0]["seed"] + 1,
                  detail=f"{res.episodes} episodes, next seed {seed}")

    def ctrl_c_twice(progress) -> None:
        signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGINT)  # the second one raises KeyboardInterrupt here

    try:
        with first_ctrl_c_stops() as stop:
            collect(recipe, out, episodes=3, resume=True, stop=stop, on_episode=ctrl_c_twice)
        faults.record("a second Ctrl-C aborts", False, detail="no KeyboardInterrupt")
    except KeyboardInterrupt:
        ds = _load(out)
        faults.record("a second Ctrl-C keeps every committed episode", ds.num_episodes == 2,
                      lost_data=ds.num_episodes < 2, detail=f"{ds.num_episodes} episodes")
