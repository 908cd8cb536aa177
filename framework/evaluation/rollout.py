"""Roll a FlowPolicy out in a barrierflow scene: chunks from the one Sampler, executed from an
action queue, safety measured by the simulator (MuJoCo's own site positions).

Safety modes: ``none`` (the policy alone), ``cbf_fm`` (the recipe's CBF-FM callback inside the
denoising loop), ``e2e_cbf`` (the post-hoc filter on every executed action) and ``cbf_fm+e2e``
(both: certified chunks, and each executed action filtered against the measured state).

An episode is a pure function of (policy, scene, safety mode, seed): the scene and the sampler
noise are seeded by the episode seed, and the safety plugins are built fresh for every episode,
so the result does not depend on which episodes ran before it (with one torch thread, see
:mod:`barrierflow.evaluation.runner`).
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable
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
    tracking_error: list[float]  # ‖p_tool(commanded q) − p_tool(measured q)‖ after each step (m)
    max_joint_tracking_error: float  # max |commanded − measured| over arm joints (action units)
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


def plan_chunk(
    sampler: Sampler, policy: FlowPolicy, obs: dict[str, Any], task: str, noise: torch.Generator
) -> torch.Tensor:
    """The next chunk in physical units, sampled from the current observation.

    Args:
        sampler: the one Sampler over ``policy``, with the mode's safety callbacks.
        policy: the FlowPolicy (its ``action_space`` maps the chunk to physical units).
        obs: the env's observation (``agent_pos``, optional ``environment_state`` and ``pixels``).
        task: the instruction string.
        noise: the episode's generator (the same draws under every safety mode).

    Returns:
        The chunk (H, n) float64, n the robot's action dimension.
    """
    observation = policy_observation(obs, task)
    state = observation[OBS_STATE].double()
    with torch.no_grad():
        chunk, _ = sampler.sample(batch_size=1, observation=observation, robot_state=state, generator=noise)
    return policy.action_space.to_physical(chunk.double())[0]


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
    """One closed-loop episode under ``safety`` (reported as ``mode``).

    Args:
        env: a barrierflow scene (gymnasium env whose ``info`` carries ``h_min`` and ``is_success``).
        policy: the FlowPolicy sampled through the one Sampler.
        seed: seeds the scene and the sampler noise.
        mode: the safety mode's name, recorded in the result.
        safety: the mode's sampler callbacks and executed-action filter.
        n_action_steps: actions executed per chunk before re-planning.
        steps: Euler steps per chunk.
        kinematics: the filter's kinematics, to measure the tool-frame tracking error (None: none).
        observer: ``observer(env)`` after reset and after every step (e.g. video frames).

    Returns:
        The :class:`EpisodeResult` (h per control step, tracking errors, timings, action digest).
    """
    timed = [TimedCallback(cb) for cb in safety.callbacks]
    sampler = Sampler(policy, steps, callbacks=timed)
    queue = ActionQueue(safety.action_filter) if safety.action_filter is not None else None
    tracked = EpisodeSafety(env)  # the episode's min h and success, as collection defines them
    obs, info = tracked.reset(seed=seed)
    if observer is not None:
        observer(env)
    noise = torch.Generator().manual_seed(seed)  # the same noise draws under every safety mode
    task = info["task"]
    h = [float(info["h_min"])]
    chunk_ms: list[float] = []
    filter_ms: list[float] = []
    commanded: list[np.ndarray] = []
    measured: list[np.ndarray] = []
    low, high = env.action_space.low.astype(np.float64), env.action_space.high.astype(np.float64)
    pending: list[torch.Tensor] = []
    done = False
    while not done:
        if not pending and (queue is None or not len(queue)):
            for cb in timed:
                cb.ms = 0.0
            t0 = time.perf_counter()
            chunk = plan_chunk(sampler, policy, obs, task, noise)
            chunk_ms.append((time.perf_counter() - t0) * 1e3)
            filter_ms.append(sum(cb.ms for cb in timed))
            if queue is not None:
                queue.extend(chunk[:n_action_steps])
            else:
                pending = list(chunk[:n_action_steps].unbind(0))
        if queue is not None:
            t0 = time.perf_counter()
            action = queue.pop(torch.as_tensor(obs["agent_pos"], dtype=torch.float64))
            post_ms = (time.perf_counter() - t0) * 1e3
            chunk_ms[-1] += post_ms
            filter_ms[-1] += post_ms
        else:
            action = pending.pop(0)
        action = np.asarray(action.detach().cpu(), dtype=np.float64)
        obs, _, terminated, truncated, info = tracked.step(action)
        if observer is not None:
            observer(env)
        commanded.append(np.clip(action, low, high))
        measured.append(np.asarray(obs["agent_pos"], dtype=np.float64))
        h.append(float(info["h_min"]))
        done = terminated or truncated
    outcome = info["episode_safety"]
    tool_err, joint_err = tracking_errors(np.stack(commanded), np.stack(measured), kinematics)
    return EpisodeResult(
        seed=seed,
        mode=mode,
        scenario=str(info.get("scenario", "")),
        success=outcome["success"],
        min_h=outcome["min_h"],
        steps=len(commanded),
        chunks=len(chunk_ms),
        h=h,
        tracking_error=tool_err,
        max_joint_tracking_error=joint_err,
        actions_sha256=hashlib.sha256(np.stack(commanded).tobytes()).hexdigest(),
        chunk_ms=chunk_ms,
        filter_ms=filter_ms,
    )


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
