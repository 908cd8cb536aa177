"""Tiny offline π0 / π0.5 / SmolVLA with random weights, for tests and benchmarks.

π0 and π0.5 hard-code their Gemma sizes (``get_gemma_config``) and PaliGemma's config
(``CONFIG_MAPPING["paligemma"]``); :func:`tiny_architecture` replaces both while a policy
is built (8 heads and equal depths kept, as the joint attention needs) and the
multi-modal projector is resized to the tiny width. SmolVLA is built from a tiny local
SmolVLM directory (:func:`make_tiny_vlm`). Nothing touches the network.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch
from lerobot.utils.constants import OBS_STATE
from torch import nn

from barrierflow.policies.lerobot.adapter import ADAPTERS
from barrierflow.policies.lerobot.tokenizer import make_byte_tokenizer

TINY_FILE = "barrierflow_tiny.json"
KINDS = tuple(ADAPTERS)  # the LeRobot types barrierflow adapts: one table, in adapter.py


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


def _modeling(kind: str) -> Any:
    if kind == "pi0":
        from lerobot.policies.pi0 import modeling_pi0 as m
    elif kind == "pi05":
        from lerobot.policies.pi05 import modeling_pi05 as m
    else:
        raise ValueError(f"kind={kind!r}: tiny PaliGemma variants exist for 'pi0' and 'pi05'")
    return m


@contextlib.contextmanager
def tiny_architecture(kind: str, spec: TinySpec) -> Iterator[None]:
    """While active, π0/π0.5 build with ``spec``'s Gemma/SigLIP sizes instead of 2B/300M."""
    m = _modeling(kind)
    from transformers import PaliGemmaConfig

    original_get, original_mapping = m.get_gemma_config, m.CONFIG_MAPPING

    def get_gemma_config(variant: str) -> Any:
        width = spec.width if variant == "gemma_2b" else spec.expert_width
        return m.GemmaConfig(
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

    m.get_gemma_config = get_gemma_config
    m.CONFIG_MAPPING = {"paligemma": paligemma, "gemma": gemma}
    try:
        yield
    finally:
        m.get_gemma_config, m.CONFIG_MAPPING = original_get, original_mapping


def build_policy(config: Any, spec: TinySpec | None = None) -> nn.Module:
    """Instantiate the LeRobot policy class of ``config`` (tiny sizes when ``spec`` is given)."""
    from lerobot.policies.factory import get_policy_class

    cls = get_policy_class(config.type)
    if spec is None or config.type == "smolvla":
        policy = cls(config)
    else:
        with tiny_architecture(config.type, spec):
            policy = cls(config)
        paligemma = policy.model.paligemma_with_expert.paligemma
        paligemma.model.multi_modal_projector.linear = nn.Linear(spec.vision_width, spec.width)
        paligemma.config.vision_config.projection_dim = spec.width
    if spec is not None:
        policy.barrierflow_tiny = spec
    return policy


def make_tiny_vlm(directory: str | Path, spec: TinySpec = TinySpec()) -> Path:
    """Write a tiny SmolVLM (config, processor, byte tokenizer; no weights) to ``directory``."""
    from transformers import (
        SmolVLMConfig,
        SmolVLMImageProcessor,
        SmolVLMProcessor,
        SmolVLMVideoProcessor,
    )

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
    """A randomly initialised tiny ``PI0Policy`` / ``PI05Policy`` / ``SmolVLAPolicy`` on CPU.

    SmolVLA needs ``vlm_dir`` (where :func:`make_tiny_vlm` writes its backbone).
    """
    from lerobot.configs import FeatureType, PolicyFeature
    from lerobot.policies.factory import make_policy_config

    if kind not in KINDS:
        raise ValueError(f"kind={kind!r}: expected one of {KINDS}")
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
    )
    if kind == "smolvla":
        if vlm_dir is None:
            raise ValueError(
                "make_tiny_policy('smolvla'): pass vlm_dir= (a folder for the tiny VLM)"
            )
        if not (Path(vlm_dir) / "config.json").is_file():
            make_tiny_vlm(vlm_dir, spec)
        common.update(
            vlm_model_name=str(vlm_dir),
            load_vlm_weights=False,
            num_vlm_layers=2 * spec.depth,
            expert_width_multiplier=0.5,
            resize_imgs_with_padding=res,
            num_steps=num_steps,
        )
    else:
        common.update(image_resolution=res, num_inference_steps=num_steps)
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
    """Record a tiny policy's spec (and copy SmolVLA's tiny VLM) so the loader can rebuild it."""
    spec = getattr(policy, "barrierflow_tiny", None)
    if spec is None:
        return
    payload: dict[str, Any] = {"spec": asdict(spec)}
    if policy.config.type == "smolvla":
        import shutil

        shutil.copytree(policy.config.vlm_model_name, directory / "vlm", dirs_exist_ok=True)
        payload["vlm_dir"] = "vlm"
    (directory / TINY_FILE).write_text(json.dumps(payload, indent=2))
