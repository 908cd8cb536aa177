"""Fine-tuning LeRobot flow policies through barrierflow's Trainer (``policy: pi0 | pi05 | smolvla | …``).

``training_step`` runs LeRobot's pre-processor (normalisation, tokenisation) on the
collated LeRobotDataset batch and returns the policy's own flow-matching ``forward`` loss.

Fields read from ``policy_config`` (:class:`~barrierflow.policies.lerobot.config.LeRobotConfig` or any object
with these attributes): ``type``, ``pretrained_path``, ``tokenizer_path``, ``chunk_size``,
``n_action_steps``, ``num_steps``, ``normalization`` (from scratch only: a pretrained
policy keeps its own modes), ``max_action_dim``, ``max_state_dim``,
``freeze_vision_encoder``, ``train_expert_only``, ``dtype`` and ``overrides`` (LeRobot
config fields as-is; the extra key ``tiny`` — ``true`` or a dict of
:class:`~barrierflow.policies.lerobot.tiny.TinySpec` fields — builds a tiny random-weight
variant, as the CPU benchmark does).
"""

from __future__ import annotations

import shutil
import tempfile
import weakref
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch

from barrierflow.policies.lerobot.adapter import LeRobotFlowPolicy, adapter_class
from barrierflow.policies.lerobot.loading import (
    load_lerobot_policy,
    resolve_pretrained,
    save_lerobot_policy,
    saved_tokenizer,
)
from barrierflow.policies.lerobot.processors import action_space_of, make_processors
from barrierflow.policies.lerobot.tiny import TinySpec, build_policy, make_tiny_policy
from barrierflow.policies.lerobot.tokenizer import make_byte_tokenizer
from barrierflow.training import PolicyModule


class LeRobotPolicyModule(PolicyModule):
    """A LeRobot policy with its processors; ``self.policy`` holds every trained parameter."""

    def __init__(
        self, policy: Any, preprocessor: Any, postprocessor: Any, tokenizer: Any = None
    ) -> None:
        super().__init__()
        self.policy = policy
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor
        self.tokenizer = tokenizer
        config = policy.config
        self.optim.lr = config.optimizer_lr
        self.optim.betas = tuple(config.optimizer_betas)
        self.optim.eps = config.optimizer_eps
        self.optim.weight_decay = config.optimizer_weight_decay
        self._flow: LeRobotFlowPolicy | None = None

    def training_step(self, batch: dict[str, Any], step: int) -> dict[str, torch.Tensor]:
        """LeRobot pre-processing, then the policy's own flow-matching loss."""
        batch = self.preprocessor(dict(batch))
        device = next(self.policy.parameters()).device
        batch = {k: v.to(device) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        loss, _ = self.policy.forward(batch)
        return {"loss": loss}

    def delta_indices(self) -> dict[str, list[int]]:
        """Action chunk offsets (and observation offsets where the policy asks for them)."""
        config = self.policy.config
        out = {"action": list(config.action_delta_indices)}
        if config.observation_delta_indices is not None:
            for key in config.input_features:
                out[key] = list(config.observation_delta_indices)
        return out

    def flow_policy(self) -> LeRobotFlowPolicy:
        """The policy for the Sampler (shares this module's weights and processors)."""
        if self._flow is None:
            space = action_space_of(self.policy, self.postprocessor)
            cls = adapter_class(self.policy.config.type, "policy")
            self._flow = cls(self.policy, space, self.preprocessor, self.postprocessor)
        return self._flow

    def hparams(self) -> dict[str, Any]:
        """The LeRobot config (JSON-able) and the tiny spec, if any."""
        import draccus

        spec = getattr(self.policy, "barrierflow_tiny", None)
        return {
            "lerobot_type": self.policy.config.type,
            "lerobot_config": draccus.encode(self.policy.config),
            "tiny": asdict(spec) if spec else None,
        }

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write a LeRobot-format directory that ``from_lerobot(directory)`` samples from."""
        return save_lerobot_policy(
            self.policy, directory, self.preprocessor, self.postprocessor, self.tokenizer
        )


def _features(dataset_meta: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    from lerobot.configs import FeatureType
    from lerobot.utils.feature_utils import dataset_to_policy_features

    features = dataset_to_policy_features(dataset_meta.features)
    outputs = {k: f for k, f in features.items() if f.type is FeatureType.ACTION}
    inputs = {k: f for k, f in features.items() if f.type is not FeatureType.ACTION}
    return inputs, outputs


def _lerobot_fields(pc: Any, adapter: type[LeRobotFlowPolicy], from_scratch: bool) -> dict[str, Any]:
    from lerobot.configs import NormalizationMode

    chunk = int(pc.chunk_size)
    fields: dict[str, Any] = {
        "chunk_size": chunk,
        "n_action_steps": int(getattr(pc, "n_action_steps", None) or chunk),
        adapter.steps_field: int(pc.num_steps),
        "freeze_vision_encoder": bool(pc.freeze_vision_encoder),
        "train_expert_only": bool(pc.train_expert_only),
        **adapter.lerobot_fields(pc),
    }
    for name in ("max_action_dim", "max_state_dim"):
        if getattr(pc, name, None) is not None:
            fields[name] = int(getattr(pc, name))
    if from_scratch:
        mode = NormalizationMode(pc.normalization)
        fields["normalization_mapping"] = {
            "VISUAL": NormalizationMode.IDENTITY,
            "STATE": mode,
            "ACTION": mode,
        }
    return fields


def build_policy_module(policy_config: Any, dataset_meta: Any) -> LeRobotPolicyModule:
    """A trainable :class:`LeRobotPolicyModule` for ``policy_config`` on ``dataset_meta``'s data."""
    kind = policy_config.type
    adapter = adapter_class(kind, "policy")
    overrides = dict(getattr(policy_config, "overrides", None) or {})
    tiny = overrides.pop("tiny", None)
    pretrained = getattr(policy_config, "pretrained_path", None)
    inputs, outputs = _features(dataset_meta)
    if "action" not in outputs:
        raise ValueError(
            f"dataset: no 'action' feature (features: {sorted(dataset_meta.features)})"
        )
    fields = {**_lerobot_fields(policy_config, adapter, pretrained is None), **overrides}
    fields.update(input_features=inputs, output_features=outputs)
    tokenizer, vlm_dir = None, None
    if getattr(policy_config, "tokenizer_path", None):
        from transformers import AutoTokenizer

        tokenizer = AutoTokenizer.from_pretrained(policy_config.tokenizer_path)
    if pretrained is not None:
        directory = resolve_pretrained(pretrained)
        policy = load_lerobot_policy(directory, type=kind, overrides=fields)
        tokenizer = tokenizer if tokenizer is not None else saved_tokenizer(directory)
    elif tiny:
        spec = TinySpec(**tiny) if isinstance(tiny, dict) else TinySpec()
        vlm_dir = tempfile.mkdtemp(prefix="barrierflow_tiny_vlm_") if adapter.tiny_backbone_dir else None
        steps = fields.pop(adapter.steps_field)
        policy = make_tiny_policy(
            kind, outputs["action"].shape[0], 0, fields.pop("chunk_size"), spec=spec, num_steps=steps,
            vlm_dir=vlm_dir, **fields,
        )
        tokenizer = tokenizer if tokenizer is not None else make_byte_tokenizer()
    else:
        from lerobot.policies.factory import make_policy_config

        policy = build_policy(make_policy_config(kind, device="cpu", **fields))
    pre, post = make_processors(policy, dict(dataset_meta.stats), tokenizer)
    module = LeRobotPolicyModule(policy, pre, post, tokenizer)
    if vlm_dir is not None:  # saving copies the tiny backbone from there: it lives as long as the module
        weakref.finalize(module, shutil.rmtree, vlm_dir, ignore_errors=True)
    return module
