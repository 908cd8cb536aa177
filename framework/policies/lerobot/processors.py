"""LeRobot's own pre/post-processors, with an injectable tokenizer, and the exact action space.

π0/π0.5 processors name ``google/paligemma-3b-pt-224`` and would fetch it from the hub;
:func:`make_processors` builds LeRobot's pipelines unchanged except that the tokenizer
step receives a tokenizer *object*. :func:`action_space_of` reads the unnormaliser of
the post-processor and returns the :class:`~barrierflow.flow.ActionSpace` that inverts it
exactly (and drops π0's padding to ``max_action_dim``).
"""

from __future__ import annotations

import contextlib
import functools
import importlib
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import torch

from barrierflow.flow.action_space import ActionSpace, inverse_affine

PREPROCESSOR_FILE = "policy_preprocessor.json"
POSTPROCESSOR_FILE = "policy_postprocessor.json"


@contextlib.contextmanager
def _injected_tokenizer(config: Any, tokenizer: Any) -> Iterator[None]:
    """While active, the policy's processor module builds its tokenizer step with ``tokenizer``."""
    if tokenizer is None:
        yield
        return
    module = importlib.import_module(
        config.__class__.__module__.replace("configuration_", "processor_")
    )
    original = module.TokenizerProcessorStep
    module.TokenizerProcessorStep = functools.partial(original, tokenizer=tokenizer)
    try:
        yield
    finally:
        module.TokenizerProcessorStep = original


def stats_from(stats: Any = None, dataset_meta: Any = None) -> dict[str, dict[str, Any]] | None:
    """Normalisation stats from a stats mapping or a ``LeRobotDatasetMetadata`` (``.stats``)."""
    if stats is not None and dataset_meta is not None:
        raise ValueError("pass stats= or dataset_meta=, not both")
    if dataset_meta is not None:
        stats = dataset_meta.stats
    if stats is not None and not isinstance(stats, Mapping):
        raise ValueError(
            f"stats: expected a mapping feature -> {{stat: values}}, got {type(stats).__name__}"
        )
    return None if stats is None else dict(stats)


def make_processors(
    policy: Any,
    stats: Mapping[str, Any] | None = None,
    tokenizer: Any = None,
    pretrained_dir: str | Path | None = None,
) -> tuple[Any, Any]:
    """LeRobot's ``(preprocessor, postprocessor)`` for ``policy``: loaded from ``pretrained_dir``
    (``policy_preprocessor.json``) when it holds them, else built from ``stats``."""
    from lerobot.policies.factory import make_pre_post_processors

    config = policy.config
    saved = pretrained_dir is not None and (Path(pretrained_dir) / PREPROCESSOR_FILE).is_file()
    if saved and stats is None:
        overrides = (
            {"tokenizer_processor": {"tokenizer": tokenizer}} if tokenizer is not None else {}
        )
        return make_pre_post_processors(
            config, pretrained_path=str(pretrained_dir), preprocessor_overrides=overrides
        )
    with _injected_tokenizer(config, tokenizer):
        return make_pre_post_processors(config, dataset_stats=stats)


def _unnormalizer(postprocessor: Any) -> Any:
    from lerobot.processor import AbsoluteActionsProcessorStep, UnnormalizerProcessorStep

    found = None
    for step in getattr(postprocessor, "steps", []):
        if isinstance(step, AbsoluteActionsProcessorStep) and step.enabled:
            raise ValueError(
                "postprocessor: relative actions (use_relative_actions=True) make the physical "
                "action depend on the state; barrierflow's affine ActionSpace does not support them"
            )
        if isinstance(step, UnnormalizerProcessorStep):
            found = step
    return found


def action_space_of(policy: Any, postprocessor: Any) -> ActionSpace:
    """The affine map LeRobot's post-processor applies to ``policy``'s actions, plus unpadding."""
    from lerobot.configs import FeatureType, NormalizationMode

    config = policy.config
    dim = config.output_features["action"].shape[0]
    policy_dim = config.max_action_dim
    step = _unnormalizer(postprocessor)
    mode = (
        NormalizationMode.IDENTITY
        if step is None
        else step.norm_map.get(FeatureType.ACTION, NormalizationMode.IDENTITY)
    )
    # ``_tensor_stats`` holds what the unnormaliser computes with (also after loading from disk).
    stats = None if step is None else step._tensor_stats.get("action")
    if mode == NormalizationMode.IDENTITY or stats is None:
        if mode != NormalizationMode.IDENTITY:
            raise ValueError(
                f"postprocessor: action normalisation {mode.value} but no 'action' stats; "
                "pass stats= (or dataset_meta=) to from_lerobot"
            )
        return ActionSpace(torch.ones(dim), policy_dim=policy_dim)

    # LeRobot divides by std + eps (MEAN_STD): a zero std is then a valid, constant dimension
    return ActionSpace(*inverse_affine(stats, mode, step.eps, "action", std_eps=step.eps), policy_dim)

