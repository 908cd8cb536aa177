"""Run (mode, seed) episodes in this process or in K worker processes, streaming results.

Determinism: every episode is a pure function of (checkpoint, recipe, mode, seed, its batch) —
see :mod:`barrierflow.evaluation.rollout` — and every episode runs with one torch thread (threaded
float reductions could otherwise round differently). The batches are fixed by the jobs and
``batch`` alone (:func:`batches`), never by the workers, so the per-episode results, executed
actions included, are bit-identical for every ``workers`` K and from one run to the next.
Wall-clock fields (:data:`~barrierflow.evaluation.rollout.TIMING_FIELDS`) are not.

Workers are spawned processes that ignore SIGINT and send each episode as it ends: a Ctrl-C
reaches the parent, which stops them and keeps every episode already finished.
"""

from __future__ import annotations

import multiprocessing
import os
import queue
import signal
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from barrierflow.config import Recipe, from_dict
from barrierflow.evaluation.rollout import EpisodeResult, plan_chunks, run_episodes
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
    """A world and a policy in one process; ``runner(mode, seeds)`` plays one batch of episodes."""

    spec: EvalSpec
    world: World
    policy: Any
    recipe: Recipe = field(init=False)
    extra_worlds: list[World] = field(init=False, default_factory=list)  # for batches of more than one

    def __post_init__(self) -> None:
        self.recipe = self.spec.typed_recipe

    @classmethod
    def build(cls, spec: EvalSpec) -> EpisodeRunner:
        recipe = spec.typed_recipe
        return cls(spec, build_world(recipe), load_policy(recipe, spec.checkpoint, spec.lerobot_dir))

    def worlds(self, n: int) -> list[World]:
        """``n`` worlds, one per env of a batch: this runner's own, then more built as needed."""
        while len(self.extra_worlds) < n - 1:
            self.extra_worlds.append(build_world(self.recipe))
        return [self.world, *self.extra_worlds[: n - 1]]

    def __call__(self, mode: str, seeds: list[int]) -> Iterator[EpisodeResult]:
        """Play ``seeds`` under ``mode`` as one batch; yield each result as its episode ends."""
        worlds = self.worlds(len(seeds))
        frames: dict[int, list[np.ndarray]] = {
            seed: [] for seed in seeds if seed in self.spec.video_seeds and self.spec.frames_dir is not None
        }

        def filming(world: World, seed: int) -> Callable[[Any], None] | None:
            return (lambda env: frames[seed].append(world.render(env))) if seed in frames else None

        policy_cfg = self.recipe.policy
        for result in run_episodes(
            [w.env for w in worlds],
            self.policy,
            seeds,
            mode,
            build_safety(self.recipe, self.world.kinematics, mode),
            policy_cfg.n_action_steps or policy_cfg.chunk_size,
            policy_cfg.num_steps,
            kinematics=self.world.kinematics,
            observers=[filming(w, s) for w, s in zip(worlds, seeds, strict=True)],
        ):
            if result.seed in frames:
                save_frames(Path(self.spec.frames_dir), mode, result.seed, np.stack(frames.pop(result.seed)))
            yield result

    def close(self) -> None:
        """Release the worlds built for batches (``world`` belongs to whoever passed it)."""
        for world in self.extra_worlds:
            world.close()
        self.extra_worlds.clear()


    def preflight(self, modes: list[str], seed: int) -> None:
        """One chunk and one executed action per mode from ``seed``'s first observation, so that
        errors only sampling reveals (e.g. a step count the filter rejects) surface before any
        episode starts."""
        from barrierflow.flow import ActionQueue, Sampler

        obs, info = self.world.env.reset(seed=seed)
        for mode in modes:
            safety = build_safety(self.recipe, self.world.kinematics, mode)
            sampler = Sampler(self.policy, self.recipe.policy.num_steps, callbacks=safety.callbacks)
            chunk = plan_chunks(sampler, self.policy, [obs], [info["task"]], [torch.Generator().manual_seed(seed)])[0]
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
_RESULTS: Any = None  # the queue a worker sends each finished episode to


def _init_worker(spec: EvalSpec, results: Any) -> None:
    global _WORKER, _RESULTS
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(1)
    _WORKER, _RESULTS = EpisodeRunner.build(spec), results


def _run_task(task: tuple[str, list[int]]) -> None:
    assert _WORKER is not None, "worker not initialised"
    for result in _WORKER(*task):
        _RESULTS.put(result.to_dict())


def batches(jobs: list[tuple[str, int]], batch: int) -> list[tuple[str, list[int]]]:
    """The jobs as (mode, seeds) batches of at most ``batch`` consecutive seeds of one mode, in the
    order of their first job (``batch=1``: the jobs themselves, in order)."""
    if isinstance(batch, bool) or not isinstance(batch, int) or batch < 1:
        raise ValueError(f"batch={batch!r}: expected an integer of at least 1")
    first = {job: i for i, job in enumerate(jobs)}
    by_mode: dict[str, list[int]] = {}
    for mode, seed in jobs:
        by_mode.setdefault(mode, []).append(seed)
    tasks = [(mode, seeds[i : i + batch]) for mode, seeds in by_mode.items() for i in range(0, len(seeds), batch)]
    return sorted(tasks, key=lambda task: first[(task[0], task[1][0])])


def run_jobs(
    spec: EvalSpec,
    jobs: list[tuple[str, int]],
    workers: int = 1,
    runner: EpisodeRunner | None = None,
    batch: int = 1,
) -> Iterator[EpisodeResult]:
    """Yield the result of every (mode, seed) job as it finishes (in any order with several
    workers or a batch of several). ``workers=1`` runs in this process, reusing ``runner`` when
    given; each worker plays whole batches (:func:`batches`)."""
    if workers < 1:
        raise ValueError(f"--workers={workers}: expected at least 1")
    tasks = batches(jobs, batch)
    if workers == 1:
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        built = None
        try:
            runner = runner or (built := EpisodeRunner.build(spec))
            for mode, seeds in tasks:
                yield from runner(mode, seeds)
        finally:
            torch.set_num_threads(threads)
            if built is not None:
                built.close()
                built.world.close()
        return
    ctx = multiprocessing.get_context("spawn")
    results = ctx.Queue()
    pool = ctx.Pool(min(workers, len(tasks)), initializer=_init_worker, initargs=(spec, results))
    try:
        finished = pool.map_async(_run_task, tasks, chunksize=1)
        for _ in range(len(jobs)):
            while True:
                try:
                    record = results.get(timeout=0.2)
                    break
                except queue.Empty:
                    if finished.ready():
                        finished.get()  # a worker's error, raised here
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
    batch: int = 1,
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
        batch: episodes of one mode stepped in lockstep, their chunks sampled in one batched call.

    Returns:
        ``done`` plus the new results, sorted by seed, then mode.
    """
    from tqdm import tqdm

    order = {(mode, seed): i for i, (seed, mode) in enumerate((s, m) for s in seeds for m in modes)}
    finished = {(r.mode, r.seed) for r in done}
    jobs = [job for job in order if job not in finished]
    results: list[EpisodeResult] = [r for r in done if (r.mode, r.seed) in order]
    desc = f"eval ×{workers}" + (f" batch {batch}" if batch > 1 else "")
    with tqdm(total=len(order), initial=len(results), desc=desc, unit="episode", disable=not progress) as bar:
        for result in run_jobs(spec, jobs, workers, runner, batch) if jobs else ():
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
