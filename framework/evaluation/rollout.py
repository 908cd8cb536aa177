"""Roll a FlowPolicy out in a barrierflow scene: chunks from the one Sampler, executed from an
action queue, safety measured by the simulator (MuJoCo's own site positions).

Safety modes: ``none`` (the policy alone), ``cbf_fm`` (the recipe's CBF-FM callback inside the
denoising loop), ``e2e_cbf`` (the post-hoc filter on every executed action) and ``cbf_fm+e2e``
(both: certified chunks, and each executed action filtered against the measured state).
The policy and both filters see the env's observation, late and noisy under ``env.sensing_latency``
and ``env.state_noise`` (:mod:`barrierflow.sim.sensing`); h, success and the tracking error are
always MuJoCo's true state.

An episode is a pure function of (policy, scene, safety mode, seed, the seeds sharing its batch):
the scene and the sampler noise are seeded by the episode seed alone (each episode draws its noise
from its own generator, whatever its batch position), and the safety plugins are built fresh for
every batch, so the result does not depend on which episodes ran before it (with one torch
thread, see :mod:`barrierflow.evaluation.runner`). Its batch enters only through float rounding:
float32 matrix products round differently for another number of rows, see ``barrierflow eval``'s
``--batch``.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
import torch
from lerobot.utils.constants import OBS_STATE

from barrierflow.flow import ActionQueue, FlowPolicy, Sampler, SamplerCallback, StepContext
from barrierflow.sim.episode import EpisodeSafety

SafetyMode = Literal["none", "cbf_fm", "e2e_cbf", "cbf_fm+e2e"]
#: fields of an :class:`EpisodeResult` that are wall-clock measurements (differ run to run)
TIMING_FIELDS = ("chunk_ms", "filter_ms")


@dataclass
class Safety:
    """What a safety mode adds: sampler callbacks (CBF-FM) and/or an executed-action filter (E2E-CBF)."""

    callbacks: list[Any]
    action_filter: Any = None


@dataclass
class EpisodeResult:
    """One episode: outcome, the simulator's barrier value per control step (``h[0]`` at reset),
    the tracking error per step, timing per chunk and a digest of every executed action."""

    seed: int
    mode: str
    scenario: str
    success: bool
    min_h: float
    steps: int
    chunks: int
    h: list[float]
    tracking_error: list[float]  # ‖p_tool(commanded q) − p_tool(true q)‖ after each step (m): MuJoCo's q,
    max_joint_tracking_error: float  # max |commanded − true| over arm joints (action units); not the sensed q
    actions_sha256: str
    chunk_ms: list[float] = field(default_factory=list)  # policy + filter, per chunk
    filter_ms: list[float] = field(default_factory=list)  # the safety filter's own share, per chunk

    @property
    def safe(self) -> bool:
        return self.min_h >= 0.0

    @property
    def max_tracking_error(self) -> float:
        return max(self.tracking_error, default=0.0)

    def to_dict(self) -> dict[str, Any]:
        """JSON record (``safe`` included)."""
        return asdict(self) | {"safe": self.safe}

    @classmethod
    def from_dict(cls, record: dict[str, Any]) -> EpisodeResult:
        """Inverse of :meth:`to_dict`."""
        return cls(**{k: v for k, v in record.items() if k != "safe"})


class TimedCallback(SamplerCallback):
    """Runs ``inner``'s hooks and adds up their wall time in ``ms`` (the filter's own cost)."""

    def __init__(self, inner: SamplerCallback) -> None:
        self.inner = inner
        self.ms = 0.0

    def _timed(self, hook: Callable[[StepContext], Any], ctx: StepContext) -> Any:
        t0 = time.perf_counter()
        out = hook(ctx)
        self.ms += (time.perf_counter() - t0) * 1e3
        return out

    def on_sample_start(self, ctx: StepContext) -> None:
        self._timed(self.inner.on_sample_start, ctx)

    def on_velocity(self, ctx: StepContext) -> torch.Tensor | None:
        return self._timed(self.inner.on_velocity, ctx)

    def on_step_end(self, ctx: StepContext) -> None:
        self._timed(self.inner.on_step_end, ctx)

    def on_sample_end(self, ctx: StepContext) -> None:
        self._timed(self.inner.on_sample_end, ctx)


def policy_observation(obs: dict[str, Any], task: str) -> dict[str, Any]:
    """Env observation → a batch of one in LeRobot's policy-input format, by LeRobot's own
    ``preprocess_observation`` (the feature names the policies were trained on: state and object
    poses (1, n) float32, each camera (1, 3, H, W) float32 in [0, 1]), plus the task string."""
    from lerobot.envs.utils import preprocess_observation

    pixels = {cam: np.ascontiguousarray(img) for cam, img in obs.get("pixels", {}).items()}
    return {**preprocess_observation({**obs, "pixels": pixels}), "task": task}


def batch_observations(observations: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Batches of one (:func:`policy_observation`) → one batch of B, each tensor concatenated along
    the batch dimension and the tasks a list, as LeRobot batches vector envs (B = 1: unchanged)."""
    if len(observations) == 1:
        return observations[0]
    first = observations[0]
    out = {k: torch.cat([o[k] for o in observations]) for k in first if k != "task"}
    return {**out, "task": [o["task"] for o in observations]}


def plan_chunks(
    sampler: Sampler,
    policy: FlowPolicy,
    obs: Sequence[dict[str, Any]],
    tasks: Sequence[str],
    noise: Sequence[torch.Generator],
) -> torch.Tensor:
    """The next chunk of B envs in physical units, sampled in one batched call.

    Args:
        sampler: the one Sampler over ``policy``, with the mode's safety callbacks.
        policy: the FlowPolicy (its ``action_space`` maps the chunks to physical units).
        obs: each env's observation (``agent_pos``, optional ``environment_state`` and ``pixels``).
        tasks: each env's instruction string.
        noise: each env's episode generator: env i's noise is drawn from ``noise[i]`` alone, the
            same draws under every safety mode and for every batch it shares.

    Returns:
        The chunks (B, H, n) float64, n the robot's action dimension.
    """
    observation = batch_observations([policy_observation(o, t) for o, t in zip(obs, tasks, strict=True)])
    state = observation[OBS_STATE].double()
    z0 = torch.cat([sampler.noise((1, *sampler.chunk_shape), g, torch.float32, torch.device("cpu")) for g in noise])
    with torch.inference_mode():  # as LeRobot's own rollout; ~15 % less per-operation overhead than no_grad
        chunk, _ = sampler.sample(z0=z0, observation=observation, robot_state=state)
    return policy.action_space.to_physical(chunk.double())


class _Episode:
    """One env's episode inside the lockstep of :func:`run_episodes`: its noise, action queue and records."""

    def __init__(self, env: Any, seed: int, safety: Safety, observer: Callable[[Any], None] | None) -> None:
        self.env, self.seed, self.observer = env, seed, observer
        self.tracked = EpisodeSafety(env)  # the episode's min h and success, as collection defines them
        self.obs, self.info = self.tracked.reset(seed=seed)
        self._observe()
        self.noise = torch.Generator().manual_seed(seed)  # the same noise draws under every safety mode
        self.task = self.info["task"]
        self.queue = ActionQueue(safety.action_filter) if safety.action_filter is not None else None
        self.pending: list[torch.Tensor] = []
        self.h = [float(self.info["h_min"])]
        self.chunk_ms: list[float] = []
        self.filter_ms: list[float] = []
        self.commanded: list[np.ndarray] = []
        self.true_q: list[np.ndarray] = []  # MuJoCo's joint state after each step (the policy may see it late)
        self.low = env.action_space.low.astype(np.float64)
        self.high = env.action_space.high.astype(np.float64)
        self.done = False

    def _observe(self) -> None:
        if self.observer is not None:
            self.observer(self.env)

    @property
    def needs_chunk(self) -> bool:
        return not self.pending and (self.queue is None or not len(self.queue))

    def receive(self, chunk: torch.Tensor, chunk_ms: float, filter_ms: float) -> None:
        """Queue the actions to execute of a new chunk (n_action_steps, n), with its share of the planning time."""
        self.chunk_ms.append(chunk_ms)
        self.filter_ms.append(filter_ms)
        if self.queue is not None:
            self.queue.extend(chunk)
        else:
            self.pending = list(chunk.unbind(0))

    def step(self) -> None:
        """Execute the next action (through the post-hoc filter against the measured state, if any)."""
        if self.queue is not None:
            t0 = time.perf_counter()
            action = self.queue.pop(torch.as_tensor(self.obs["agent_pos"], dtype=torch.float64))
            post_ms = (time.perf_counter() - t0) * 1e3
            self.chunk_ms[-1] += post_ms
            self.filter_ms[-1] += post_ms
        else:
            action = self.pending.pop(0)
        action = np.asarray(action.detach().cpu(), dtype=np.float64)
        self.obs, _, terminated, truncated, self.info = self.tracked.step(action)
        self._observe()
        self.commanded.append(np.clip(action, self.low, self.high))
        self.true_q.append(np.asarray(self.env.unwrapped.agent_pos(), dtype=np.float64))
        self.h.append(float(self.info["h_min"]))
        self.done = terminated or truncated

    def result(self, mode: str, kinematics: Any) -> EpisodeResult:
        outcome = self.info["episode_safety"]
        commanded = np.stack(self.commanded)
        tool_err, joint_err = tracking_errors(commanded, np.stack(self.true_q), kinematics)
        return EpisodeResult(
            seed=self.seed,
            mode=mode,
            scenario=str(self.info.get("scenario", "")),
            success=outcome["success"],
            min_h=outcome["min_h"],
            steps=len(self.commanded),
            chunks=len(self.chunk_ms),
            h=self.h,
            tracking_error=tool_err,
            max_joint_tracking_error=joint_err,
            actions_sha256=hashlib.sha256(commanded.tobytes()).hexdigest(),
            chunk_ms=self.chunk_ms,
            filter_ms=self.filter_ms,
        )


def run_episodes(
    envs: Sequence[Any],
    policy: FlowPolicy,
    seeds: Sequence[int],
    mode: str,
    safety: Safety,
    n_action_steps: int,
    steps: int,
    kinematics: Any = None,
    observers: Sequence[Callable[[Any], None] | None] | None = None,
) -> Iterator[EpisodeResult]:
    """Closed-loop episodes under ``safety`` (reported as ``mode``), env i playing seed i, stepped
    in lockstep: on a control step where envs need a chunk, all of them are sampled in one batched
    :meth:`Sampler.sample` call (the receding horizon makes every env re-plan on the same steps);
    a finished episode drops out of the batch. One env is the unbatched episode.

    A lockstep of wrapped envs rather than ``gymnasium.vector.SyncVectorEnv``: a vector env steps
    every sub-env on every call (an ended one is reset, or fails with autoreset disabled), so
    episodes could not drop out, and the videos need each sub-env itself.

    Args:
        envs: barrierflow scenes (gymnasium envs whose ``info`` carries ``h_min`` and ``is_success``).
        policy: the FlowPolicy sampled through the one Sampler.
        seeds: one per env; seeds its scene and its sampler noise.
        mode: the safety mode's name, recorded in the results.
        safety: the mode's sampler callbacks (shared by the batch: per-sample state lives in
            ``StepContext.scratch``) and executed-action filter (each episode has its own queue).
        n_action_steps: actions executed per chunk before re-planning.
        steps: Euler steps per chunk.
        kinematics: the filter's kinematics, to measure the tool-frame tracking error (None: none).
        observers: per env, ``observer(env)`` after reset and after every step (e.g. video frames).

    Yields:
        Each episode's :class:`EpisodeResult` as it ends (h per control step, tracking errors,
        action digest; ``chunk_ms`` and ``filter_ms`` are each batched call's time divided by
        the episodes it planned for).
    """
    if len(envs) != len(seeds):
        raise ValueError(f"seeds: one per env, got {len(seeds)} seeds for {len(envs)} envs")
    timed = [TimedCallback(cb) for cb in safety.callbacks]
    sampler = Sampler(policy, steps, callbacks=timed)
    observers = observers or [None] * len(envs)
    active = [_Episode(env, seed, safety, obs) for env, seed, obs in zip(envs, seeds, observers, strict=True)]
    while active:
        planning = [e for e in active if e.needs_chunk]
        if planning:
            for cb in timed:
                cb.ms = 0.0
            t0 = time.perf_counter()
            chunks = plan_chunks(
                sampler, policy, [e.obs for e in planning], [e.task for e in planning], [e.noise for e in planning]
            )
            share = (time.perf_counter() - t0) * 1e3 / len(planning)
            filter_share = sum(cb.ms for cb in timed) / len(planning)
            for e, chunk in zip(planning, chunks, strict=True):
                e.receive(chunk[:n_action_steps], share, filter_share)
        for e in active:
            e.step()
        for e in active:
            if e.done:
                yield e.result(mode, kinematics)
        active = [e for e in active if not e.done]


def run_episode(
    env: Any,
    policy: FlowPolicy,
    seed: int,
    mode: str,
    safety: Safety,
    n_action_steps: int,
    steps: int,
    kinematics: Any = None,
    observer: Callable[[Any], None] | None = None,
) -> EpisodeResult:
    """One closed-loop episode: :func:`run_episodes` with one env (arguments as there)."""
    return next(run_episodes([env], policy, [seed], mode, safety, n_action_steps, steps, kinematics, [observer]))


def tracking_errors(commanded: np.ndarray, measured: np.ndarray, kinematics: Any) -> tuple[list[float], float]:
    """Per step, how far the executed arm is from where it was told to be: the tool-frame
    distance ‖p(q_cmd) − p(q_meas)‖ (empty without kinematics) and the largest joint error over
    the dimensions that move a frame (a gripper closed on an object is not a tracking error)."""
    joints = getattr(kinematics, "joints", None)
    moving = [j is not None for j in joints] if joints else [True] * commanded.shape[1]
    joint = float(np.abs(commanded - measured)[:, moving].max()) if len(commanded) else 0.0
    if kinematics is None:
        return [], joint
    with torch.no_grad():
        q = torch.as_tensor(np.stack([commanded, measured]), dtype=torch.float64)
        p = kinematics.position(q)
    return (p[0] - p[1]).norm(dim=-1).tolist(), joint
