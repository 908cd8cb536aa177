"""SmolVLA as a FlowPolicy: the state in the prefix, and its tiny offline SmolVLM backbone.

A tiny SmolVLA is built from a tiny local SmolVLM directory (:func:`make_tiny_vlm`), copied
beside the policy's weights when it is saved, so the loader rebuilds it with no network.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import torch

from barrierflow.policies.lerobot.adapter import OBS_LANGUAGE_TOKENS, LeRobotFlowPolicy, PrefixCondition
from barrierflow.policies.lerobot.tiny import TinySpec
from barrierflow.policies.lerobot.tokenizer import make_byte_tokenizer

TINY_VLM_DIR = "vlm"  # a saved tiny SmolVLA's backbone, beside its weights


class SmolVLAFlowPolicy(LeRobotFlowPolicy):
    """SmolVLA: state in the prefix; ``denoise_step`` crops the cache back to the prefix itself."""

    steps_field = "num_steps"
    tiny_backbone_dir = True

    def __init__(self, policy: Any, *args: Any, **kwargs: Any) -> None:
        if policy.config.adapt_to_pi_aloha:
            raise ValueError(
                "SmolVLA with adapt_to_pi_aloha=True post-processes actions non-linearly; "
                "barrierflow's affine ActionSpace cannot represent it"
            )
        super().__init__(policy, *args, **kwargs)

    @classmethod
    def tiny_fields(cls, spec: TinySpec, vlm_dir: str | Path | None) -> dict[str, Any]:
        if vlm_dir is None:
            raise ValueError("make_tiny_policy('smolvla'): pass vlm_dir= (a folder for the tiny VLM)")
        if not (Path(vlm_dir) / "config.json").is_file():
            make_tiny_vlm(vlm_dir, spec)
        return dict(
            vlm_model_name=str(vlm_dir),
            load_vlm_weights=False,
            num_vlm_layers=2 * spec.depth,
            expert_width_multiplier=0.5,
            resize_imgs_with_padding=(spec.image_size, spec.image_size),
        )

    @classmethod
    def prepare_config(cls, config: Any, directory: Path, spec: TinySpec | None) -> None:
        if spec is not None:
            config.vlm_model_name = str(directory / TINY_VLM_DIR)
        config.load_vlm_weights = False  # every weight comes from model.safetensors

    @classmethod
    def save_tiny_backbone(cls, policy: Any, directory: Path) -> dict[str, Any]:
        shutil.copytree(policy.config.vlm_model_name, directory / TINY_VLM_DIR, dirs_exist_ok=True)
        return {"vlm_dir": TINY_VLM_DIR}

    def _prefix(self, batch: dict[str, Any]) -> PrefixCondition:
        from lerobot.policies.common.vla_utils import make_att_2d_masks

        policy, model = self.policy, self.policy.model
        images, img_masks = policy.prepare_images(batch)
        state = policy.prepare_state(batch)
        tokens, masks = batch[OBS_LANGUAGE_TOKENS], batch["observation.language.attention_mask"]
        embs, pad_masks, att_masks = model.embed_prefix(
            images, img_masks, tokens, masks, state=state
        )
        _, cache = model.vlm_with_expert.forward(
            attention_mask=make_att_2d_masks(pad_masks, att_masks),
            position_ids=torch.cumsum(pad_masks, dim=1) - 1,
            past_key_values=None,
            inputs_embeds=[embs, None],
            use_cache=policy.config.use_cache,
        )
        return PrefixCondition(pad_masks, cache, batch=batch)


def make_tiny_vlm(directory: str | Path, spec: TinySpec | None = None) -> Path:
    """Write a tiny SmolVLM (config, processor, byte tokenizer; no weights) of ``spec``'s sizes
    (default :class:`TinySpec`) to ``directory``."""
    from transformers import (
        SmolVLMConfig,
        SmolVLMImageProcessor,
        SmolVLMProcessor,
        SmolVLMVideoProcessor,
    )

    spec = spec or TinySpec()
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tokenizer = make_byte_tokenizer()
    text = dict(
        model_type="llama",
        hidden_size=spec.width,
        intermediate_size=spec.mlp_dim,
        num_hidden_layers=2 * spec.depth,
        num_attention_heads=4,
        num_key_value_heads=2,
        head_dim=spec.head_dim * 2,
        vocab_size=len(tokenizer),
        pad_token_id=0,
    )
    vision = dict(
        hidden_size=spec.vision_width,
        intermediate_size=spec.mlp_dim,
        num_hidden_layers=1,
        num_attention_heads=2,
        image_size=spec.image_size,
        patch_size=spec.patch_size // 2,
    )
    config = SmolVLMConfig(
        vision_config=vision,
        text_config=text,
        scale_factor=2,
        pad_token_id=0,
        image_token_id=tokenizer.convert_tokens_to_ids("<image>"),
    )
    config.save_pretrained(str(directory))
    image_processor = SmolVLMImageProcessor(
        size={"longest_edge": spec.image_size}, max_image_size={"longest_edge": spec.image_size}
    )
    video_processor = SmolVLMVideoProcessor(
        size={"longest_edge": spec.image_size}, max_image_size={"longest_edge": spec.image_size}
    )
    SmolVLMProcessor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        video_processor=video_processor,
        image_seq_len=1,
    ).save_pretrained(str(directory))
    return directory
