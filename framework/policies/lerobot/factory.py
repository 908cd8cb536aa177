"""``from_lerobot``: a LeRobot flow policy (π0, π0.5, SmolVLA, …; object or directory) as a FlowPolicy."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from barrierflow.policies.lerobot.adapter import LeRobotFlowPolicy, adapter_class
from barrierflow.policies.lerobot.loading import (
    load_lerobot_policy,
    resolve_pretrained,
    saved_tokenizer,
)
from barrierflow.policies.lerobot.processors import action_space_of, make_processors, stats_from


def from_lerobot(
    policy: Any,
    stats: Any = None,
    *,
    dataset_meta: Any = None,
    tokenizer: Any = None,
    preprocessor: Any = None,
    postprocessor: Any = None,
    device: str = "cpu",
) -> LeRobotFlowPolicy:
    """Wrap ``policy`` (a ``PI0Policy``/``PI05Policy``/``SmolVLAPolicy`` or any registered LeRobot
    type's, a local directory or a hub id) for barrierflow's Sampler, through its type's adapter.

    Normalisation comes from ``preprocessor``/``postprocessor`` when given, else LeRobot's
    processors are built from ``stats`` / ``dataset_meta.stats`` or loaded from the
    policy's directory. ``tokenizer`` (any Hugging Face tokenizer object) replaces the one
    LeRobot would download. The adapter's ``action_space`` inverts the post-processor's
    action unnormalisation exactly and drops the padding to ``max_action_dim``.
    """
    directory = None
    if isinstance(policy, str | Path):
        directory = resolve_pretrained(policy)
        policy = load_lerobot_policy(directory, device=device)
        tokenizer = tokenizer if tokenizer is not None else saved_tokenizer(directory)
    kind = getattr(getattr(policy, "config", None), "type", None)
    adapter = adapter_class(kind, f"policy ({type(policy).__name__})")
    if (preprocessor is None) != (postprocessor is None):
        raise ValueError("pass both preprocessor= and postprocessor= (LeRobot's pair) or neither")
    if preprocessor is None:
        try:
            preprocessor, postprocessor = make_processors(
                policy, stats_from(stats, dataset_meta), tokenizer, pretrained_dir=directory
            )
        except OSError as err:
            raise OSError(
                f"building LeRobot's {kind} processors failed ({err}); offline, pass tokenizer= "
                "(a tokenizer object, e.g. AutoTokenizer.from_pretrained(LOCAL_DIR))"
            ) from err
    return adapter(policy, action_space_of(policy, postprocessor), preprocessor, postprocessor)


def load_flow_policy(config: Any, checkpoint: str | Path, pretrained: str | Path | None = None) -> LeRobotFlowPolicy:
    """The registry's loader (:class:`~barrierflow.config.policy.PolicyType`): a LeRobot policy is
    saved in LeRobot's own format, so it loads from ``pretrained`` (not the run's checkpoint)."""
    if pretrained is None:
        raise ValueError(f"policy.type={config.type!r}: pass --lerobot-dir with the saved LeRobot policy")
    return from_lerobot(pretrained)
