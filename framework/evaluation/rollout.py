"""Roll a FlowPolicy out in a barrierflow scene: chunks from the one Sampler, executed from an
action queue, safety measured by the simulator (MuJoCo's own site positions).

Safety modes: ``none`` (the policy alone), ``cbf_fm`` (the recipe's CBF-FM callback inside the
denoising loop), ``e2e_cbf`` (the post-hoc filter on every executed action) and ``cbf_fm+e2e``
(both: certified chunks, and each executed action filtered against the measured state).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
import torch

from barrierflow.flow import FlowPolicy, Sampler

SafetyMode = Literal["none", "cbf_fm", "e2e_cbf", "cbf_fm+e2e"]


@dataclass
class Safety:
    """What a safety mode adds: sampler callbacks (CBF-FM) and/or an executed-action filter (E2E-CBF)."""

    callbacks: list[Any]
    action_filter: Any = None


@dataclass
class EpisodeResult:
    """One episode: success, the simulator's minimum barrier value, and timing."""

    seed: int
    mode: str
    success: bool
    min_h: float
    steps: int
    chunks: int
    ms_per_chunk: float

    @property
    def safe(self) -> bool:
        return self.min_h >= 0.0


def policy_observation(obs: dict[str, Any], task: str) -> dict[str, Any]:
    """Env observation → the LeRobot feature names the policies were trained on."""
    out: dict[str, Any] = {
        "observation.state": torch.as_tensor(obs["agent_pos"], dtype=torch.float32),
        "task": task,
    }
    if "environment_state" in obs:
        out["observation.environment_state"] = torch.as_tensor(obs["environment_state"], dtype=torch.float32)
    for cam, img in obs.get("pixels", {}).items():
        out[f"observation.images.{cam}"] = torch.as_tensor(np.ascontiguousarray(img))
    return out


def run_episode(
    env: Any,
    policy: FlowPolicy,
    seed: int,
    mode: str,
    safety: Safety,
    n_action_steps: int,
    steps: int,
) -> EpisodeResult:
    """One closed-loop episode under ``safety`` (reported as ``mode``)."""
    from barrierflow.plugins import FilteredActionQueue

    sampler = Sampler(policy, steps, callbacks=safety.callbacks)
    queue = FilteredActionQueue(safety.action_filter) if safety.action_filter is not None else None
    obs, info = env.reset(seed=seed)
    noise = torch.Generator().manual_seed(seed)  # the same noise draws under every safety mode
    task = info["task"]
    min_h, success, chunk_ms, n_steps = float(info["h_min"]), False, [], 0
    pending: list[torch.Tensor] = []
    done = False
    while not done:
        if not pending and (queue is None or not len(queue)):
            observation = policy_observation(obs, task)
            state = observation["observation.state"].double()[None]
            t0 = time.perf_counter()
            with torch.no_grad():
                chunk, _ = sampler.sample(
                    batch_size=1, observation=observation, robot_state=state, generator=noise
                )
            chunk = policy.action_space.to_physical(chunk.double())[0]
            chunk_ms.append((time.perf_counter() - t0) * 1e3)
            if queue is not None:
                queue.extend(chunk[:n_action_steps])
            else:
                pending = list(chunk[:n_action_steps].unbind(0))
        current = torch.as_tensor(obs["agent_pos"], dtype=torch.float64)
        action = queue.pop(current) if queue is not None else pending.pop(0)
        obs, _, terminated, truncated, info = env.step(action.numpy())
        n_steps += 1
        min_h = min(min_h, float(info["h_min"]))
        success = success or bool(info["is_success"])
        done = terminated or truncated
    return EpisodeResult(seed, mode, success, min_h, n_steps, len(chunk_ms), float(np.mean(chunk_ms)))


def evaluate(
    env: Any,
    policy: FlowPolicy,
    safety_by_mode: dict[str, Safety],
    seeds: list[int],
    n_action_steps: int,
    steps: int,
    progress: bool = True,
) -> list[EpisodeResult]:
    """Every seed under every safety mode (same seeds side by side), with a progress bar."""
    from tqdm import tqdm

    jobs = [(mode, seed) for seed in seeds for mode in safety_by_mode]
    results = []
    for mode, seed in tqdm(jobs, desc="eval", unit="episode", disable=not progress):
        results.append(run_episode(env, policy, seed, mode, safety_by_mode[mode], n_action_steps, steps))
    return results


def summarize(results: list[EpisodeResult]) -> list[dict[str, Any]]:
    """Per mode: safety % (episodes whose simulator min h ≥ 0), success %, mean min h, latency."""
    rows = []
    for mode in dict.fromkeys(r.mode for r in results):
        rs = [r for r in results if r.mode == mode]
        rows.append(
            {
                "mode": mode,
                "episodes": len(rs),
                "safety": float(np.mean([r.safe for r in rs])),
                "success": float(np.mean([r.success for r in rs])),
                "safe_success": float(np.mean([r.safe and r.success for r in rs])),
                "mean_min_h": float(np.mean([r.min_h for r in rs])),
                "ms_per_chunk": float(np.mean([r.ms_per_chunk for r in rs])),
            }
        )
    return rows


def episode_dicts(results: list[EpisodeResult]) -> list[dict[str, Any]]:
    """Per-episode records for result files."""
    return [asdict(r) | {"safe": r.safe} for r in results]
