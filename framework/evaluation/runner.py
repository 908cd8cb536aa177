"""Run (mode, seed) episodes in this process or in K worker processes, streaming results.

Determinism: every episode is a pure function of (checkpoint, recipe, mode, seed) — see
:mod:`barrierflow.evaluation.rollout` — and every episode runs with one torch thread (threaded
float reductions could otherwise round differently), so the per-episode results, executed
actions included, are bit-identical for every ``workers`` K and from one run to the next.
Wall-clock fields (:data:`~barrierflow.evaluation.rollout.TIMING_FIELDS`) are not.

Workers are spawned processes that ignore SIGINT: a Ctrl-C reaches the parent, which stops them
and keeps every episode already finished.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from barrierflow.config import Recipe, from_dict
from barrierflow.evaluation.rollout import EpisodeResult, plan_chunk, run_episode
from barrierflow.evaluation.worlds import World, build_safety, build_world


@dataclass(frozen=True)
class EvalSpec:
    """Everything a worker needs to rebuild the evaluation (plain data, picklable)."""

    recipe: dict[str, Any]  # the resolved recipe (``to_dict``)
    checkpoint: str  # a `barrierflow fit` run or checkpoint directory
    lerobot_dir: str | None = None
    video_seeds: tuple[int, ...] = ()
    frames_dir: str | None = None  # where episodes of ``video_seeds`` leave their frames

    @property
    def typed_recipe(self) -> Recipe:
        return from_dict(Recipe, self.recipe)


def load_policy(recipe: Recipe, checkpoint: str | Path, lerobot_dir: str | None) -> Any:
    """The FlowPolicy of a checkpoint through the policy registry: from the run's ``checkpoint``,
    or from ``lerobot_dir`` for policies saved in LeRobot's own format."""
    from barrierflow.config.policy import policy_type

    return policy_type(recipe.policy.type).load(recipe.policy, Path(checkpoint), lerobot_dir)


@dataclass
class EpisodeRunner:
    """A world and a policy in one process; ``runner(mode, seed)`` plays one episode."""

    spec: EvalSpec
    world: World
    policy: Any
    recipe: Recipe = field(init=False)

    def __post_init__(self) -> None:
        self.recipe = self.spec.typed_recipe

    @classmethod
    def build(cls, spec: EvalSpec) -> EpisodeRunner:
        recipe = spec.typed_recipe
        return cls(spec, build_world(recipe), load_policy(recipe, spec.checkpoint, spec.lerobot_dir))

    def __call__(self, mode: str, seed: int) -> EpisodeResult:
        frames: list[np.ndarray] = []
        record = seed in self.spec.video_seeds and self.spec.frames_dir is not None
        policy_cfg = self.recipe.policy
        result = run_episode(
            self.world.env,
            self.policy,
            seed,
            mode,
            build_safety(self.recipe, self.world.kinematics, mode),
            policy_cfg.n_action_steps or policy_cfg.chunk_size,
            policy_cfg.num_steps,
            kinematics=self.world.kinematics,
            observer=(lambda env: frames.append(self.world.render(env))) if record else None,
        )
        if record:
            save_frames(Path(self.spec.frames_dir), mode, seed, np.stack(frames))
        return result


    def preflight(self, modes: list[str], seed: int) -> None:
        """One chunk and one executed action per mode from ``seed``'s first observation, so that
        errors only sampling reveals (e.g. a step count the filter rejects) surface before any
        episode starts."""
        from barrierflow.flow import ActionQueue, Sampler

        obs, info = self.world.env.reset(seed=seed)
        for mode in modes:
            safety = build_safety(self.recipe, self.world.kinematics, mode)
            sampler = Sampler(self.policy, self.recipe.policy.num_steps, callbacks=safety.callbacks)
            chunk = plan_chunk(sampler, self.policy, obs, info["task"], torch.Generator().manual_seed(seed))
            if safety.action_filter is not None:
                queue = ActionQueue(safety.action_filter)
                queue.extend(chunk)
                queue.pop(torch.as_tensor(obs["agent_pos"], dtype=torch.float64))


def frames_path(frames_dir: Path, mode: str, seed: int) -> Path:
    """Where the video frames of one episode are kept until the side-by-side video is made."""
    return frames_dir / f"{mode}__{seed}.npz"


def save_frames(frames_dir: Path, mode: str, seed: int, frames: np.ndarray) -> None:
    """Write an episode's frames (T, H, W, 3) uint8 atomically."""
    frames_dir.mkdir(parents=True, exist_ok=True)
    final = frames_path(frames_dir, mode, seed)
    tmp = final.with_name(f".{final.stem}.{os.getpid()}.tmp.npz")
    np.savez_compressed(tmp, frames=frames)
    os.replace(tmp, final)


_WORKER: EpisodeRunner | None = None


def _init_worker(spec: EvalSpec) -> None:
    global _WORKER
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)
    _WORKER = EpisodeRunner.build(spec)


def _run_job(job: tuple[str, int]) -> dict[str, Any]:
    assert _WORKER is not None, "worker not initialised"
    return _WORKER(*job).to_dict()


def run_jobs(
    spec: EvalSpec,
    jobs: list[tuple[str, int]],
    workers: int = 1,
    runner: EpisodeRunner | None = None,
) -> Iterator[EpisodeResult]:
    """Yield the result of every (mode, seed) job as it finishes (in any order with several
    workers). ``workers=1`` runs in this process, reusing ``runner`` when given."""
    if workers < 1:
        raise ValueError(f"--workers={workers}: expected at least 1")
    if workers == 1:
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            runner = runner or EpisodeRunner.build(spec)
            for mode, seed in jobs:
                yield runner(mode, seed)
        finally:
            torch.set_num_threads(threads)
        return
    ctx = multiprocessing.get_context("spawn")
    pool = ctx.Pool(min(workers, len(jobs)), initializer=_init_worker, initargs=(spec,))
    try:
        for record in pool.imap_unordered(_run_job, jobs, chunksize=1):
            yield EpisodeResult.from_dict(record)
        pool.close()
    except BaseException:
        pool.terminate()
        raise
    finally:
        pool.join()


def evaluate(
    spec: EvalSpec,
    modes: list[str],
    seeds: list[int],
    workers: int = 1,
    runner: EpisodeRunner | None = None,
    on_result: Callable[[EpisodeResult], None] | None = None,
    progress: bool = True,
    done: list[EpisodeResult] = (),
) -> list[EpisodeResult]:
    """Every seed under every mode (the same seeds side by side) that is not already ``done``.

    Args:
        spec: what a worker needs to rebuild the evaluation.
        modes: safety modes (see :data:`barrierflow.evaluation.worlds.MODES`).
        seeds: episode seeds, each run under every mode.
        workers: episodes in parallel processes (1: this process, reusing ``runner``).
        runner: an already built runner for ``workers=1``, or None.
        on_result: sees each new result as soon as it finishes (e.g. to stream it to disk).
        progress: show a tqdm bar on stderr.
        done: results already finished (a resumed evaluation); they are not rerun.

    Returns:
        ``done`` plus the new results, sorted by seed, then mode.
    """
    from tqdm import tqdm

    order = {(mode, seed): i for i, (seed, mode) in enumerate((s, m) for s in seeds for m in modes)}
    finished = {(r.mode, r.seed) for r in done}
    jobs = [job for job in order if job not in finished]
    results: list[EpisodeResult] = [r for r in done if (r.mode, r.seed) in order]
    with tqdm(total=len(order), initial=len(results), desc=f"eval ×{workers}", unit="episode",
              disable=not progress) as bar:
        for result in run_jobs(spec, jobs, workers, runner) if jobs else ():
            results.append(result)
            if on_result is not None:
                on_result(result)
            bar.update()
            bar.set_postfix_str(progress_line(results, modes))
    return sorted(results, key=lambda r: order[(r.mode, r.seed)])


def progress_line(results: list[EpisodeResult], modes: list[str]) -> str:
    """``mode safe/success/done`` for every mode, for the progress bar."""
    parts = []
    for mode in modes:
        done = [r for r in results if r.mode == mode]
        parts.append(f"{mode} {sum(r.safe for r in done)}/{sum(r.success for r in done)}/{len(done)}")
    return "safe/succ/n: " + " ".join(parts)
