"""LeRobot π0 / π0.5 / SmolVLA as a :class:`barrierflow.flow.FlowPolicy`.

``condition`` runs LeRobot's pre-processor and builds the prefix KV cache once;
``velocity`` calls the policy's own ``denoise_step`` (LeRobot time ``t = 1 − τ``,
velocity ``noise − actions``, flipped by :func:`barrierflow.flow.flip_time`). The loop
is barrierflow's :class:`~barrierflow.flow.Sampler`, so safety callbacks apply unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

from barrierflow.flow import ActionSpace, Sampler, SamplerCallback, SampleTrace, flip_time

OBS_LANGUAGE_TOKENS = "observation.language.tokens"


@dataclass
class PrefixCondition:
    """What ``condition`` computed once per chunk: the prefix cache and its padding mask."""

    prefix_pad_masks: torch.Tensor
    past_key_values: Any
    state: torch.Tensor | None = None  # π0 only: the padded, normalised state for the suffix
    batch: dict[str, Any] = field(default_factory=dict)  # the pre-processed observation


class LeRobotFlowPolicy:
    """Base adapter: pre-processing, time flip, sampling helpers; subclasses build the prefix."""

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
        return int(self.policy.config.num_inference_steps)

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

    # --- per-policy parts --------------------------------------------------------------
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


def _paligemma_prefix(
    model: Any, images: Any, img_masks: Any, tokens: Any, masks: Any
) -> tuple[Any, Any]:
    """The prefix pass of π0/π0.5's ``sample_actions`` (which exposes no method for it alone)."""
    from lerobot.policies.common.vla_utils import make_att_2d_masks, prepare_attention_masks_4d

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


class PI0FlowPolicy(LeRobotFlowPolicy):
    """π0: images + language in the prefix, state in the suffix (``denoise_step(state, …)``)."""

    def _prefix(self, batch: dict[str, Any]) -> PrefixCondition:
        images, img_masks = self.policy._preprocess_images(batch)
        tokens, masks = batch[OBS_LANGUAGE_TOKENS], batch["observation.language.attention_mask"]
        pad_masks, cache = _paligemma_prefix(self.policy.model, images, img_masks, tokens, masks)
        return PrefixCondition(
            pad_masks, cache, state=self.policy.prepare_state(batch), batch=batch
        )


class PI05FlowPolicy(LeRobotFlowPolicy):
    """π0.5: the state is tokenised into the prompt; ``denoise_step`` takes no state."""

    def _prefix(self, batch: dict[str, Any]) -> PrefixCondition:
        images, img_masks = self.policy._preprocess_images(batch)
        tokens, masks = batch[OBS_LANGUAGE_TOKENS], batch["observation.language.attention_mask"]
        pad_masks, cache = _paligemma_prefix(self.policy.model, images, img_masks, tokens, masks)
        return PrefixCondition(pad_masks, cache, batch=batch)


class SmolVLAFlowPolicy(LeRobotFlowPolicy):
    """SmolVLA: state in the prefix; ``denoise_step`` crops the cache back to the prefix itself."""

    def __init__(self, policy: Any, *args: Any, **kwargs: Any) -> None:
        if policy.config.adapt_to_pi_aloha:
            raise ValueError(
                "SmolVLA with adapt_to_pi_aloha=True post-processes actions non-linearly; "
                "barrierflow's affine ActionSpace cannot represent it"
            )
        super().__init__(policy, *args, **kwargs)

    @property
    def num_steps(self) -> int:
        return int(self.policy.config.num_steps)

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



ADAPTERS: dict[str, type[LeRobotFlowPolicy]] = {
    "pi0": PI0FlowPolicy,
    "pi05": PI05FlowPolicy,
    "smolvla": SmolVLAFlowPolicy,
}
