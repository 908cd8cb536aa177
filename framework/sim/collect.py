"""Scripted-expert rollouts written as a LeRobotDataset v3 with LeRobot's own API.

Features: ``observation.state`` and ``action`` (float32, the robot's boundary units, see
:mod:`barrierflow.sim.robots`), ``observation.images.<camera>`` (PNG ``image`` features, HWC
uint8, or ``video``), optionally ``observation.environment_state`` (float32 object poses,
layout in the feature's ``names``), and the task string. Failed expert episodes are dropped
and the next seed is tried. Every saved episode is committed (:mod:`barrierflow.sim.commit`):
the dataset is finalised after it, so a Ctrl-C, a crash or ``kill -9`` loses at most the
episode in progress. ``resume=True`` rolls an interrupted save back to the last commit,
checks that the recipe writes the same dataset (fps, robot, recipe, features with their
shapes and names) before any rollout, and continues with the next seed.

This is library code: it raises, returns and reports through callbacks. Interruption is a
``stop`` event the caller sets (``barrierflow collect`` sets it on the first Ctrl-C); the
episode in progress is then dropped and every committed one kept.
"""

from __future__ import annotations

import os
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_IMAGES, OBS_STATE

from barrierflow.config.recipe import Recipe
from barrierflow.sim import commit
from barrierflow.sim.episode import EpisodeSafety
from barrierflow.sim.gl import check_renderer, default_backend
from barrierflow.sim.perturb import Execution, Perturbation
from barrierflow.training.checkpoint import check_writable
from barrierflow.training.lerobot_data import check_dataset, hf_progress_bars_off

#: features LeRobot adds to every dataset itself
_LEROBOT_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")


@dataclass
class CollectResult:
    """What a collection run did."""

    root: Path
    episodes: int  # episodes in the dataset now
    new_episodes: int
    frames: int
    attempts: int
    successes: int
    violating: int  # new episodes whose min h over the episode was < 0
    seconds: float
    interrupted: bool = False
    per_episode: list[dict[str, Any]] = field(default_factory=list)
    repaired: list[str] = field(default_factory=list)  # what resuming rolled back (an interrupted save)
    filtered: int = 0  # new episodes the safety filter executed (dataset.filtered_fraction)
    kept_previous: bool = False  # an --overwrite stopped before its first episode: the earlier dataset is kept

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready summary; a rate over no episodes is None (nothing ran is not a 0 % success)."""
        return {
            "root": str(self.root),
            "episodes": self.episodes,
            "new_episodes": self.new_episodes,
            "frames": self.frames,
            "attempts": self.attempts,
            "expert_success_rate": self.successes / self.attempts if self.attempts else None,
            "violation_rate": self.violating / self.new_episodes if self.new_episodes else None,
            "episodes_per_s": self.new_episodes / max(self.seconds, 1e-9) if self.attempts else None,
            "filtered_episodes": self.filtered,
            "interrupted": self.interrupted,
            "kept_previous": self.kept_previous,
        }


def make_env(recipe: Recipe, **overrides: Any):
    """The recipe's scene as a gymnasium env (its barriers from ``safety.barriers``), its observations
    late and noisy when ``env.sensing_latency`` or ``env.state_noise`` is set (:mod:`barrierflow.sim.sensing`)."""
    import gymnasium as gym

    from barrierflow.sim import ENV_IDS
    from barrierflow.sim.sensing import Sensing

    cfg = recipe.env
    if not cfg.task:
        raise ValueError(
            f"recipe {recipe.name!r}: env.task is empty; collect needs a barrierflow scene, "
            f"one of {sorted(ENV_IDS)}"
        )
    if cfg.task not in ENV_IDS:
        raise ValueError(f"env.task={cfg.task!r}: unknown task; known tasks: {sorted(ENV_IDS)}")
    barriers = list(recipe.safety.barriers) or None
    env = gym.make(ENV_IDS[cfg.task], **{**cfg.env_kwargs(barriers), **overrides})
    if cfg.sensing_latency or cfg.state_noise:
        env = Sensing(env, cfg.sensing_latency, cfg.state_noise)
    return env


def dataset_features(env: Any, environment_state: bool, use_videos: bool) -> dict[str, dict]:
    """LeRobot feature spec for ``env``'s observations and actions."""
    base = env.unwrapped
    names = base.robot.names
    dof = base.robot.dof
    feats: dict[str, dict] = {
        OBS_STATE: {"dtype": "float32", "shape": (dof,), "names": names},
        ACTION: {"dtype": "float32", "shape": (dof,), "names": names},
    }
    if environment_state:
        feats[OBS_ENV_STATE] = {
            "dtype": "float32",
            "shape": (len(base.env_state_names),),
            "names": list(base.env_state_names),
        }
    h, w = base.image_size
    for cam in base.cameras:
        feats[f"{OBS_IMAGES}.{cam}"] = {
            "dtype": "video" if use_videos else "image",
            "shape": (h, w, 3),
            "names": ["height", "width", "channels"],
        }
    return feats


def check_out(out: Path, overwrite: bool, resume: bool) -> bool:
    """Check, changing nothing, that ``out`` can take the collection; returns True when an existing
    dataset is to be resumed."""
    if overwrite and resume:
        raise ValueError("--overwrite and --resume exclude each other")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {str(out)!r}: exists and is not a directory")
    non_empty = out.is_dir() and any(out.iterdir())
    if resume:
        if not (out / "meta" / "info.json").is_file():
            raise ValueError(f"--resume: {str(out)!r} holds no LeRobot dataset (meta/info.json)")
        check_writable(out, "--out")
        return True
    if non_empty and not overwrite:
        raise ValueError(
            f"--out {str(out)!r} exists and is not empty; pass --overwrite to replace the dataset "
            "or --resume to continue it"
        )
    check_writable(out, "--out")
    if non_empty and not (out / "meta" / "info.json").is_file():
        raise ValueError(f"--overwrite: {str(out)!r} holds no LeRobot dataset (meta/info.json); refusing to delete it")
    return False


def prepare_out(out: Path, overwrite: bool, resume: bool) -> tuple[bool, Path | None]:
    """:func:`check_out`, then make way for a new dataset; returns whether an existing dataset is to be resumed,
    and the dataset an ``overwrite`` replaces, moved to a hidden sibling: kept until the new dataset has its first
    episode (:func:`drop_replaced`), put back if it never gets one (:func:`restore_unreplaced`)."""
    out = Path(out)
    if check_out(out, overwrite, resume):
        return True, None
    replaced = None
    if out.is_dir() and any(out.iterdir()):
        replaced = out.with_name(f".{out.name}.replaced-{os.getpid()}")
        shutil.rmtree(replaced, ignore_errors=True)
        out.rename(replaced)
    elif out.is_dir():
        out.rmdir()  # LeRobotDataset.create wants to make the directory itself
    return False, replaced


def drop_replaced(replaced: Path | None) -> None:
    """The new dataset has an episode: the one it replaces (or None) goes."""
    if replaced is not None:
        shutil.rmtree(replaced, ignore_errors=True)


def restore_unreplaced(out: Path, replaced: Path | None, result: CollectResult | None) -> None:
    """A collection that ended before its first episode leaves the dataset it was to replace where it was."""
    if replaced is None:
        return
    shutil.rmtree(out, ignore_errors=True)
    replaced.rename(out)
    if result is not None:
        result.episodes, result.kept_previous = episodes_in(out), True


def close_dataset(ds: Any, result: CollectResult, stop: threading.Event, t0: float) -> None:
    """End a collection's dataset: drop a half-recorded episode, write the files' footers, time the run."""
    result.interrupted = stop.is_set()
    if ds.has_pending_frames():
        ds.clear_episode_buffer()
    ds.finalize()
    result.seconds = time.perf_counter() - t0


def run_episode(
    env: Any, expert: Any, seed: int, keep_frames: bool = True, execution: Execution | None = None
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """One expert rollout (the one expert-episode loop: collection and ``bench sim``).

    Args:
        execution: what the arm executes in place of the expert's command (None: the command);
            the recorded action is always the expert's (:mod:`barrierflow.sim.perturb`).

    Returns:
        The frames (obs before the action, the expert's action; empty unless ``keep_frames``) and a
        summary: seed, success, frames, h_min (the episode's minimum barrier value), task, scenario,
        filtered (whether the safety filter executed the commands).
    """
    frames, summary = run_episode_interruptible(env, expert, seed, threading.Event(), keep_frames, execution)
    assert frames is not None
    return frames, summary


@hf_progress_bars_off()
def collect(
    recipe: Recipe,
    out: str | Path,
    episodes: int | None = None,
    overwrite: bool = False,
    resume: bool = False,
    stop: threading.Event | None = None,
    on_episode: Callable[[CollectResult], None] | None = None,
) -> CollectResult:
    """Collect expert episodes of ``recipe`` into a LeRobotDataset at ``out``.

    Args:
        recipe: the scene (``env``), its barriers (``safety.barriers``) and the dataset settings.
        out: the dataset root; must be empty or absent unless ``overwrite`` or ``resume``.
        episodes: episodes the dataset should hold in total (default ``dataset.episodes``).
        overwrite: replace the dataset in ``out``.
        resume: continue the dataset in ``out``; everything that would make it inconsistent
            (fps, robot, recipe, features) is refused before any rollout.
        stop: set it to stop after the current step; the unfinished episode is dropped.
        on_episode: called with the running result after every committed episode.

    Returns:
        What the run did (``interrupted`` when ``stop`` ended it). A new dataset that fails before its first
        episode is removed again.
    """
    n_target = int(episodes if episodes is not None else recipe.dataset.episodes)
    if n_target < 1:
        raise ValueError(f"episodes={n_target}: expected at least 1")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from barrierflow.sim.experts import make_expert

    default_backend()
    out = Path(out).expanduser().resolve()
    stop = stop or threading.Event()
    env = make_env(recipe)  # unknown task/robot fail here, before touching out
    base = env.unwrapped
    if base.cameras:
        check_renderer(base.model)
    was_empty_dir = out.is_dir() and not any(out.iterdir())
    is_resume, replaced = prepare_out(out, overwrite, resume)
    dcfg = recipe.dataset
    repo_id = dcfg.repo_id or f"barrierflow/{recipe.name}"
    features = dataset_features(env, dcfg.environment_state, dcfg.use_videos)

    def reopen() -> Any:
        return LeRobotDataset.resume(repo_id, root=out, image_writer_threads=dcfg.image_writer_threads)

    result: CollectResult | None = None
    try:
        repaired: list[str] = []
        if is_resume:
            repaired = commit.rollback(out)
            check_dataset(out, "--out")
            state = commit.read_progress(out)
            check_resumable(out, recipe, features, base.robot.name, state)
            ds = reopen()
        else:
            try:
                ds = LeRobotDataset.create(
                    repo_id,
                    fps=recipe.env.fps,
                    features=features,
                    root=out,
                    robot_type=base.robot.name,
                    use_videos=dcfg.use_videos,
                    image_writer_threads=dcfg.image_writer_threads,
                )
            except PermissionError as err:
                raise ValueError(f"--out {str(out)!r}: cannot write ({err})") from err
            ds.finalize()
            commit.write_commit(out, dcfg.seed, recipe.name, 0)
            state = {}
            ds = reopen()
        done = int(ds.meta.total_episodes)
        next_seed = int(state.get("next_seed", dcfg.seed + done))
        expert = make_expert(env)
        perturbation = Perturbation(recipe)
        result = CollectResult(out, done, 0, 0, 0, 0, 0, 0.0, repaired=list(repaired))
        t0 = time.perf_counter()
        try:
            while result.episodes < n_target and not stop.is_set():
                seed = next_seed
                execution = perturbation.for_episode(seed, expert)
                frames, summary = run_episode_interruptible(env, expert, seed, stop, execution=execution)
                if frames is None:
                    break
                next_seed += 1
                result.attempts += 1
                if not summary["success"]:
                    commit.write_progress(out, {**commit.read_progress(out), "next_seed": next_seed})
                    continue
                result.successes += 1
                for fr in frames:
                    ds.add_frame(_frame(fr, summary["task"], dcfg.environment_state))
                ds.save_episode()
                ds.finalize()  # parquet footers and episode metadata on disk: readable from here on
                result.episodes += 1
                commit.write_commit(out, next_seed, recipe.name, result.episodes)
                drop_replaced(replaced)
                replaced = None
                result.new_episodes += 1
                result.frames += summary["frames"]
                result.violating += summary["h_min"] < 0
                result.filtered += summary["filtered"]
                result.per_episode.append(summary)
                if on_episode is not None:
                    on_episode(result)
                if result.episodes < n_target and not stop.is_set():
                    ds = reopen()
        finally:
            close_dataset(ds, result, stop, t0)
    except Exception:
        if not is_resume and (result is None or result.episodes == 0):  # a failed start leaves no half dataset
            shutil.rmtree(out, ignore_errors=True)
            if was_empty_dir:
                out.mkdir()
        raise
    finally:
        env.close()
        restore_unreplaced(out, replaced, result)
    return result


def episodes_in(root: Path) -> int:
    """The episodes of the LeRobot dataset at ``root`` (its ``meta/info.json``)."""
    from barrierflow.training.lerobot_data import read_json_file

    return int(read_json_file(root / "meta" / "info.json", "dataset info").get("total_episodes", 0))


def _frame(step: dict[str, Any], task: str, environment_state: bool) -> dict[str, Any]:
    """One LeRobot frame from a rollout step."""
    obs = step["obs"]
    frame: dict[str, Any] = {
        OBS_STATE: np.asarray(obs["agent_pos"], dtype=np.float32),
        ACTION: np.asarray(step["action"], dtype=np.float32),
        "task": task,
    }
    if environment_state:
        frame[OBS_ENV_STATE] = obs["environment_state"]
    for cam, img in obs.get("pixels", {}).items():
        frame[f"{OBS_IMAGES}.{cam}"] = img
    return frame


def check_resumable(
    root: Path, recipe: Recipe, features: dict[str, dict], robot: str, progress: dict[str, Any]
) -> None:
    """Raise a ValueError naming every difference between the dataset at ``root`` and what
    ``recipe`` would write (fps, robot, recipe name, features with dtype/shape/names)."""
    from barrierflow.training.lerobot_data import read_json_file

    info = read_json_file(root / "meta" / "info.json", "dataset info")
    diffs = []
    if info.get("fps") != recipe.env.fps:
        diffs.append(f"fps {info.get('fps')} (recipe env.fps={recipe.env.fps})")
    if info.get("robot_type") != robot:
        diffs.append(f"robot {info.get('robot_type')!r} (recipe robot {robot!r})")
    if progress.get("recipe", recipe.name) != recipe.name:
        diffs.append(f"recipe {progress['recipe']!r} (resuming with {recipe.name!r})")
    stored = {k: v for k, v in info.get("features", {}).items() if k not in _LEROBOT_FEATURES}
    for key in sorted(set(stored) | set(features)):
        if key not in features:
            diffs.append(f"feature {key!r} that this recipe does not write")
        elif key not in stored:
            diffs.append(f"no feature {key!r} that this recipe writes")
        else:
            for attr in ("dtype", "shape", "names"):
                have, want = stored[key].get(attr), features[key].get(attr)
                if attr == "shape":
                    have, want = list(have or ()), list(want)
                if have != want:
                    if attr == "names" and have and want:  # long lists: the first difference
                        i = next((i for i, (x, y) in enumerate(zip(have, want, strict=False)) if x != y), 0)
                        have, want = f"[{i}]={have[i]!r}…", f"[{i}]={want[i]!r}…"
                    diffs.append(f"{key} {attr} {have} (recipe: {want})")
    if diffs:
        raise ValueError(
            f"resume: the dataset in {str(root)!r} differs from what recipe {recipe.name!r} writes: "
            + "; ".join(diffs)
            + ". Resume with the same recipe and overrides, or collect into a new output directory"
        )


def run_episode_interruptible(
    env: Any,
    expert: Any,
    seed: int,
    stop: threading.Event,
    keep_frames: bool = True,
    execution: Execution | None = None,
) -> tuple[list[dict[str, Any]] | None, dict[str, Any]]:
    """:func:`run_episode` that gives up (returns ``None`` frames) once ``stop`` is set."""
    tracked = EpisodeSafety(env)
    obs, info = tracked.reset(seed=seed)
    expert.reset()
    frames = []
    while True:
        if stop.is_set():
            return None, {}
        action = expert.act()
        if keep_frames:
            frames.append({"obs": obs, "action": action})
        executed = action if execution is None else execution(action, obs["agent_pos"])
        obs, _, terminated, truncated, info = tracked.step(executed)
        if terminated or truncated:
            break
    outcome = info["episode_safety"]
    return frames, {
        "seed": seed,
        "success": outcome["success"],
        "frames": outcome["steps"],
        "h_min": outcome["min_h"],
        "task": env.unwrapped.task,
        "scenario": getattr(env.unwrapped, "scenario", None),
        "filtered": execution is not None and execution.filtered,
    }
