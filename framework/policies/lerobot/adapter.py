"""The base of every LeRobot flow policy adapter (π0, π0.5, SmolVLA, …) as a
:class:`barrierflow.flow.FlowPolicy`, and the lookup of a type's adapter through the registry.

``condition`` runs LeRobot's pre-processor and builds the prefix KV cache once;
``velocity`` calls the policy's own ``denoise_step`` (LeRobot time ``t = 1 − τ``,
velocity ``noise − actions``, flipped by :func:`barrierflow.flow.flip_time`). The loop
is barrierflow's :class:`~barrierflow.flow.Sampler`, so safety callbacks apply unchanged.
Each type's ``modeling.py`` subclasses :class:`LeRobotFlowPolicy` with what differs: its prefix
pass, its step-count field and how its LeRobot model (or a tiny variant of it) is built.
"""

from __future__ import annotations

import importlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import torch

from barrierflow.config.policy import policy_type, policy_types
from barrierflow.flow import ActionSpace, Sampler, SamplerCallback, SampleTrace, flip_time
from barrierflow.policies.lerobot.config import LeRobotConfig

if TYPE_CHECKING:
    from torch import nn

    from barrierflow.policies.lerobot.tiny import TinySpec

OBS_LANGUAGE_TOKENS = "observation.language.tokens"


@dataclass
class PrefixCondition:
    """What ``condition`` computed once per chunk: the prefix cache and its padding mask."""

    prefix_pad_masks: torch.Tensor
    past_key_values: Any
    state: torch.Tensor | None = None  # π0 only: the padded, normalised state for the suffix
    batch: dict[str, Any] = field(default_factory=dict)  # the pre-processed observation


class LeRobotFlowPolicy:
    """Base adapter: pre-processing, time flip, sampling helpers; subclasses build the prefix.

    ``steps_field`` names the LeRobot config field holding the number of denoising steps;
    ``tiny_backbone_dir`` says whether a tiny variant writes its backbone to ``vlm_dir``."""

    steps_field: ClassVar[str]
    tiny_backbone_dir: ClassVar[bool] = False

    def __init__(
        self,
        policy: Any,
        action_space: ActionSpace,
        preprocessor: Any = None,
        postprocessor: Any = None,
    ) -> None:
        config = policy.config
        self.policy = policy
        self.preprocessor = preprocessor
        self.postprocessor = postprocessor
        self.chunk_shape = (config.chunk_size, config.max_action_dim)
        self.action_space = action_space
        self._velocity = flip_time(self.lerobot_velocity)

    @property
    def num_steps(self) -> int:
        """The policy's own number of denoising steps."""
        return int(getattr(self.policy.config, self.steps_field))

    @property
    def device(self) -> torch.device:
        return next(self.policy.parameters()).device

    def preprocess(self, observation: dict[str, Any]) -> dict[str, Any]:
        """LeRobot's pre-processor (normalise, tokenise); an already tokenised batch passes."""
        if OBS_LANGUAGE_TOKENS in observation:
            return observation
        if self.preprocessor is None:
            raise ValueError(
                "observation: it is not pre-processed (no 'observation.language.tokens') and this "
                "adapter has no preprocessor; pass stats=/dataset_meta= (and tokenizer=) to "
                "from_lerobot"
            )
        return self.preprocessor(dict(observation))

    def condition(self, observation: dict[str, Any]) -> PrefixCondition:
        """Pre-process and encode the observation once per chunk (prefix KV cache)."""
        self.policy.eval()
        with torch.no_grad():
            return self._prefix(self.preprocess(observation))

    def velocity(
        self, z: torch.Tensor, tau: torch.Tensor, condition: PrefixCondition
    ) -> torch.Tensor:
        """Canonical ``v(z, τ) = −u(z, 1 − τ)`` from the policy's ``denoise_step``."""
        return self._velocity(z, tau, condition)

    def lerobot_velocity(
        self, x_t: torch.Tensor, t: torch.Tensor, condition: PrefixCondition
    ) -> torch.Tensor:
        """LeRobot's velocity ``u = noise − actions`` at LeRobot time ``t`` (float32)."""
        with torch.no_grad():
            return self._denoise(condition, x_t, t.to(torch.float32))

    def sampler(
        self,
        callbacks: Sequence[SamplerCallback] = (),
        steps: int | None = None,
        kinematics: Any = None,
    ) -> Sampler:
        """A :class:`Sampler` over this policy (default: the policy's own step count)."""
        return Sampler(self, steps or self.num_steps, callbacks=callbacks, kinematics=kinematics)

    def sample(
        self,
        observation: dict[str, Any],
        callbacks: Sequence[SamplerCallback] = (),
        *,
        noise: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        steps: int | None = None,
        kinematics: Any = None,
        robot_state: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, SampleTrace]:
        """One chunk in physical units ``(B, H, action_dim)`` and the sampler's trace."""
        condition = self.condition(observation)
        batch_size = condition.prefix_pad_masks.shape[0]
        chunk, trace = self.sampler(callbacks, steps, kinematics).sample(
            batch_size=batch_size,
            observation=observation,
            condition=condition,
            z0=noise,
            generator=generator,
            robot_state=robot_state,
            device=self.device,
        )
        return self.action_space.to_physical(chunk), trace

    # --- per-type parts ----------------------------------------------------------------
    @classmethod
    def lerobot_fields(cls, config: LeRobotConfig) -> dict[str, Any]:
        """LeRobot config fields this type takes from ``config`` beyond those every type takes."""
        return {}

    @classmethod
    def tiny_fields(cls, spec: TinySpec, vlm_dir: str | Path | None) -> dict[str, Any]:
        """LeRobot config fields of a tiny variant of ``spec``'s sizes."""
        raise ValueError(f"{cls.__name__}: this policy type has no tiny variant")

    @classmethod
    def build(cls, config: Any, spec: TinySpec | None = None) -> nn.Module:
        """LeRobot's policy class for ``config``, instantiated; ``spec`` (a tiny variant's sizes) is
        for types whose sizes are no config fields (π0, π0.5: :mod:`~barrierflow.policies.lerobot.paligemma`)."""
        from lerobot.policies.factory import get_policy_class

        return get_policy_class(config.type)(config)

    @classmethod
    def prepare_config(cls, config: Any, directory: Path, spec: TinySpec | None) -> None:
        """Adjust LeRobot's config read from ``directory`` before its model is built."""

    @classmethod
    def save_tiny_backbone(cls, policy: Any, directory: Path) -> dict[str, Any]:
        """Copy what a tiny variant needs beside its weights; returns entries of its marker."""
        return {}

    def _prefix(self, batch: dict[str, Any]) -> PrefixCondition:
        raise NotImplementedError

    def _denoise(
        self, condition: PrefixCondition, x_t: torch.Tensor, t: torch.Tensor
    ) -> torch.Tensor:
        """LeRobot's own ``denoise_step`` on the cached prefix (π0 also takes the state)."""
        state = {} if condition.state is None else {"state": condition.state}
        return self.policy.model.denoise_step(
            **state,
            prefix_pad_masks=condition.prefix_pad_masks,
            past_key_values=condition.past_key_values,
            x_t=x_t,
            timestep=t,
        )

    def __repr__(self) -> str:
        return f"{type(self).__name__}(chunk_shape={self.chunk_shape}, {self.action_space})"


def lerobot_types() -> list[str]:
    """The registered policy types that are LeRobot flow policies (their config a LeRobotConfig)."""
    return [name for name in policy_types() if issubclass(policy_type(name).config, LeRobotConfig)]


def adapter_class(kind: Any, where: str) -> type[LeRobotFlowPolicy]:
    """The adapter of the registered LeRobot type ``kind``; else a ValueError prefixed by ``where``."""
    kinds = lerobot_types()
    if kind not in kinds:
        raise ValueError(f"{where}: type={kind!r} is not a registered LeRobot policy type; expected one of {kinds}")
    module, _, name = policy_type(kind).config.adapter.partition(":")
    return getattr(importlib.import_module(module), name)
