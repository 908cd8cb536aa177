"""Tiny offline LeRobot flow policies with random weights, for tests and benchmarks.

:func:`make_tiny_policy` builds any registered LeRobot type at :class:`TinySpec`'s sizes: the
common config fields here, the type's own from its adapter (``tiny_fields`` and ``build``: π0 and
π0.5 patch PaliGemma's sizes, :mod:`barrierflow.policies.lerobot.paligemma`; SmolVLA writes a tiny
SmolVLM, :mod:`barrierflow.policies.smolvla.modeling`). Nothing touches the network.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from lerobot.utils.constants import OBS_STATE
from torch import nn

from barrierflow.policies.lerobot.adapter import adapter_class

TINY_FILE = "barrierflow_tiny.json"


@dataclass(frozen=True)
class TinySpec:
    """Sizes of a tiny variant (JSON-saved next to its weights as ``barrierflow_tiny.json``)."""

    width: int = 16  # VLM text width (π0: PaliGemma's Gemma; SmolVLA: the Llama)
    expert_width: int = 16  # π0 action expert width (SmolVLA: width * 0.5)
    depth: int = 1  # layers of both the VLM and the expert (π0 needs them equal)
    head_dim: int = 4
    mlp_dim: int = 32
    vision_width: int = 16
    image_size: int = 32
    patch_size: int = 16
    tokenizer_max_length: int = 24


def build_policy(config: Any, spec: TinySpec | None = None) -> nn.Module:
    """Instantiate the LeRobot policy class of ``config`` (tiny sizes when ``spec`` is given)."""
    policy = adapter_class(config.type, "config").build(config, spec)
    if spec is not None:
        policy.barrierflow_tiny = spec
    return policy


def make_tiny_policy(
    kind: str,
    action_dim: int,
    state_dim: int,
    chunk_size: int,
    *,
    image_keys: Sequence[str] = ("observation.images.cam",),
    spec: TinySpec | None = None,
    num_steps: int = 10,
    seed: int = 0,
    vlm_dir: str | Path | None = None,
    **config_overrides: Any,
) -> nn.Module:
    """A randomly initialised tiny policy of the LeRobot type ``kind`` (``PI0Policy``, …) on CPU.

    SmolVLA needs ``vlm_dir`` (where :func:`~barrierflow.policies.smolvla.modeling.make_tiny_vlm`
    writes its backbone).
    """
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.factory import make_policy_config

    adapter = adapter_class(kind, "make_tiny_policy")
    spec = spec or TinySpec()
    res = (spec.image_size, spec.image_size)
    inputs = {OBS_STATE: PolicyFeature(FeatureType.STATE, (state_dim,))}
    inputs.update({k: PolicyFeature(FeatureType.VISUAL, (3, *res)) for k in image_keys})
    common = dict(
        chunk_size=chunk_size,
        n_action_steps=chunk_size,
        device="cpu",
        tokenizer_max_length=spec.tokenizer_max_length,
        input_features=inputs,
        output_features={"action": PolicyFeature(FeatureType.ACTION, (action_dim,))},
        **{adapter.steps_field: num_steps},
        **adapter.tiny_fields(spec, vlm_dir),
    )
    config = make_policy_config(kind, **{**common, **config_overrides})
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return build_policy(config, spec)


def tiny_spec_of(directory: str | Path) -> TinySpec | None:
    """The :class:`TinySpec` saved in a policy directory, or None for a full-size policy."""
    path = Path(directory) / TINY_FILE
    if not path.is_file():
        return None
    return TinySpec(**json.loads(path.read_text())["spec"])


def write_tiny_marker(policy: nn.Module, directory: Path) -> None:
    """Record a tiny policy's spec (and what its type needs beside it) so the loader can rebuild it."""
    spec = getattr(policy, "barrierflow_tiny", None)
    if spec is None:
        return
    extras = adapter_class(policy.config.type, "policy").save_tiny_backbone(policy, directory)
    payload: dict[str, Any] = {"spec": asdict(spec), **extras}
    (directory / TINY_FILE).write_text(json.dumps(payload, indent=2))
