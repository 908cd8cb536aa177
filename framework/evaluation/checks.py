"""Checks run before any episode starts: does the checkpoint fit the recipe's robot and scene?"""

from __future__ import annotations

import dataclasses
from typing import Any

from lerobot.utils.constants import OBS_IMAGES

from barrierflow.config import Recipe

IMAGE_PREFIX = f"{OBS_IMAGES}."


def check_policy_matches(policy: Any, recipe: Recipe, env: Any, trained: Recipe | None, source: str) -> None:
    """Raise one ValueError listing every way ``policy`` (trained under ``trained``, loaded from
    ``source``) cannot run in ``env`` as ``recipe`` configures it: robot, action dimension,
    chunk size, cameras, state and object-pose sizes."""
    problems = []
    if trained is not None and trained.env.robot and trained.env.robot != recipe.env.robot:
        problems.append(f"env.robot={recipe.env.robot!r}, but the checkpoint was trained on {trained.env.robot!r}")
    horizon, _ = policy.chunk_shape
    action_dim = int(env.action_space.shape[0])
    if policy.action_space.dim != action_dim:
        problems.append(
            f"action dimension: the checkpoint's policy outputs {policy.action_space.dim} values, "
            f"robot {recipe.env.robot!r} takes {action_dim}"
        )
    if horizon != recipe.policy.chunk_size:
        problems.append(
            f"policy.chunk_size={recipe.policy.chunk_size}, but the checkpoint's chunks have {horizon} actions"
        )
    n_exec = recipe.policy.n_action_steps
    if n_exec is not None and not 1 <= n_exec <= horizon:
        problems.append(f"policy.n_action_steps={n_exec}: expected 1..{horizon} (the chunk length)")
    needed = [k.removeprefix(IMAGE_PREFIX) for k in getattr(policy, "image_keys", [])]
    missing = [cam for cam in needed if cam not in recipe.env.cameras]
    if missing:
        problems.append(f"env.cameras={list(recipe.env.cameras)}: the checkpoint needs cameras {needed}")
    spec = getattr(policy, "spec", None)
    if isinstance(spec, dict):
        spaces = env.observation_space
        for key, obs_key in (("state_dim", "agent_pos"), ("env_dim", "environment_state")):
            want = int(spec.get(key, 0))
            have = int(spaces[obs_key].shape[0]) if obs_key in spaces.spaces else 0
            if want and want != have:
                problems.append(f"{obs_key}: the checkpoint expects {want} values, the scene gives {have}")
    if problems:
        raise ValueError(
            f"checkpoint {source!r} does not match recipe {recipe.name!r}: " + "; ".join(problems)
        )


#: policy fields a trained checkpoint leaves to the evaluation: how it samples and executes its chunks
SAMPLING_FIELDS = ("num_steps", "n_action_steps", "chunk_size")


def check_policy_overrides(overrides: list[str], recipe: Recipe, policy: Any, trained: Recipe | None) -> None:
    """Raise a ValueError for a ``--set policy.<field>`` that the loaded ``policy`` ignores: its network and
    training settings come from its checkpoint (the spec it was built from, else the recipe it was trained with,
    ``trained``); only :data:`SAMPLING_FIELDS` apply."""
    spec = getattr(policy, "spec", None)
    if isinstance(spec, dict) and isinstance(spec.get("policy"), dict):
        fixed = spec["policy"]
    elif trained is not None and type(trained.policy) is type(recipe.policy):
        fixed = dataclasses.asdict(trained.policy)
    else:
        return
    for item in overrides:
        key = item.split("=", 1)[0]
        field = key.removeprefix("policy.")
        if not key.startswith("policy.") or "." in field or field in SAMPLING_FIELDS or field not in fixed:
            continue
        given = getattr(recipe.policy, field, None)
        if _plain(given) != _plain(fixed[field]):
            raise ValueError(
                f"--set {item}: no effect on a trained checkpoint, whose policy has {field}={fixed[field]!r} (its "
                f"network and training settings come from the checkpoint; at evaluation only "
                f"{', '.join('policy.' + f for f in SAMPLING_FIELDS)} apply)"
            )


def _plain(value: Any) -> Any:
    """``value`` with tuples as lists (a config's tuples are lists in its JSON)."""
    return [_plain(v) for v in value] if isinstance(value, (list, tuple)) else value
