"""What π0 and π0.5 share: PaliGemma's prefix pass and their tiny PaliGemma architecture.

π0 and π0.5 hard-code their Gemma sizes (``get_gemma_config``) and PaliGemma's config
(``CONFIG_MAPPING["paligemma"]``) in their LeRobot modeling module; :func:`tiny_architecture`
replaces both while a policy is built (8 heads and equal depths kept, as the joint attention
needs) and :meth:`PaliGemmaFlowPolicy.build` resizes the multi-modal projector to the tiny width.
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType
from typing import Any, ClassVar

import torch
from torch import nn

from barrierflow.policies.lerobot.adapter import OBS_LANGUAGE_TOKENS, LeRobotFlowPolicy
from barrierflow.policies.lerobot.config import LeRobotConfig
from barrierflow.policies.lerobot.tiny import TinySpec


@contextlib.contextmanager
def tiny_architecture(modeling: ModuleType, spec: TinySpec) -> Iterator[None]:
    """While active, ``modeling`` (π0's or π0.5's) builds ``spec``'s Gemma/SigLIP sizes, not 2B/300M."""
    from transformers import PaliGemmaConfig

    original_get, original_mapping = modeling.get_gemma_config, modeling.CONFIG_MAPPING

    def get_gemma_config(variant: str) -> Any:
        width = spec.width if variant == "gemma_2b" else spec.expert_width
        return modeling.GemmaConfig(
            width=width,
            depth=spec.depth,
            mlp_dim=spec.mlp_dim,
            num_heads=8,
            num_kv_heads=1,
            head_dim=spec.head_dim,
        )

    def paligemma(**kwargs: Any) -> Any:
        vision = dict(
            model_type="siglip_vision_model",
            hidden_size=spec.vision_width,
            intermediate_size=spec.mlp_dim,
            num_hidden_layers=1,
            num_attention_heads=2,
            patch_size=spec.patch_size,
            image_size=spec.image_size,
        )
        return PaliGemmaConfig(vision_config=vision, **kwargs)

    def gemma(**kwargs: Any) -> Any:  # the expert never embeds tokens: keep its vocab small
        return original_mapping["gemma"](**{**kwargs, "vocab_size": 264})

    modeling.get_gemma_config = get_gemma_config
    modeling.CONFIG_MAPPING = {"paligemma": paligemma, "gemma": gemma}
    try:
        yield
    finally:
        modeling.get_gemma_config, modeling.CONFIG_MAPPING = original_get, original_mapping


class PaliGemmaFlowPolicy(LeRobotFlowPolicy):
    """Base of the PaliGemma policies: images + language in the prefix, ``num_inference_steps``.

    ``lerobot_modeling`` names the type's LeRobot modeling module (where its sizes are set)."""

    steps_field = "num_inference_steps"
    lerobot_modeling: ClassVar[str]

    @classmethod
    def lerobot_fields(cls, config: LeRobotConfig) -> dict[str, Any]:
        return {"dtype": config.dtype}

    @classmethod
    def tiny_fields(cls, spec: TinySpec, vlm_dir: str | Path | None) -> dict[str, Any]:
        return {"image_resolution": (spec.image_size, spec.image_size)}

    @classmethod
    def build(cls, config: Any, spec: TinySpec | None = None) -> nn.Module:
        if spec is None:
            return super().build(config)
        with tiny_architecture(importlib.import_module(cls.lerobot_modeling), spec):
            policy = super().build(config)
        paligemma = policy.model.paligemma_with_expert.paligemma
        paligemma.model.multi_modal_projector.linear = nn.Linear(spec.vision_width, spec.width)
        paligemma.config.vision_config.projection_dim = spec.width
        return policy

    def _paligemma_prefix(self, batch: dict[str, Any]) -> tuple[Any, Any]:
        """The prefix pass of π0/π0.5's ``sample_actions`` (which exposes no method for it alone):
        the prefix padding mask and KV cache."""
        from lerobot.policies.common.vla_utils import make_att_2d_masks, prepare_attention_masks_4d

        model = self.policy.model
        images, img_masks = self.policy._preprocess_images(batch)
        tokens, masks = batch[OBS_LANGUAGE_TOKENS], batch["observation.language.attention_mask"]
        embs, pad_masks, att_masks = model.embed_prefix(images, img_masks, tokens, masks)
        att_4d = prepare_attention_masks_4d(make_att_2d_masks(pad_masks, att_masks))
        position_ids = torch.cumsum(pad_masks, dim=1) - 1
        model.paligemma_with_expert.paligemma.model.language_model.config._attn_implementation = "eager"
        _, past_key_values = model.paligemma_with_expert.forward(
            attention_mask=att_4d,
            position_ids=position_ids,
            past_key_values=None,
            inputs_embeds=[embs, None],
            use_cache=True,
        )
        return pad_masks, past_key_values
