"""Our Sampler driving LeRobot's denoise_step reproduces LeRobot's own sampling loop."""

from __future__ import annotations

import pytest
import torch
from lerobot_test_data import ACTION_DIM, CHUNK, KINDS

from barrierflow.flow import FlowPolicy, SamplerCallback, StepContext

# Parity tolerance. With identical time values the two loops agree bit for bit; the
# Sampler computes LeRobot time as float32(1) - float32(k/n) where LeRobot rounds
# float32(1 - k/n), a 1-ulp difference in t that moves actions by ~1e-6.
ATOL = 1e-5


def _lerobot_chunk(adapter, observation, noise):
    """LeRobot's own predict_action_chunk -> sample_actions -> euler_integrate, same noise."""
    batch = adapter.preprocess(observation)
    return adapter.policy.predict_action_chunk(dict(batch), noise=noise.clone())


@pytest.mark.parametrize("kind", KINDS)
def test_sampler_reproduces_lerobot_sample_actions(kind, adapters, observation):
    adapter = adapters[kind]
    assert isinstance(adapter, FlowPolicy)
    assert adapter.chunk_shape == (CHUNK, 32)  # padded to max_action_dim, as LeRobot samples
    noise = torch.randn(2, *adapter.chunk_shape, generator=torch.Generator().manual_seed(7))
    ours, _ = adapter.sampler().sample(observation=observation, z0=noise.clone())
    theirs = _lerobot_chunk(adapter, observation, noise)
    assert theirs.shape == (2, CHUNK, ACTION_DIM)
    assert theirs.abs().max() > 0.1  # a real, non-degenerate output
    torch.testing.assert_close(ours[..., :ACTION_DIM], theirs, atol=ATOL, rtol=0)
    # a different noise gives a different chunk: the comparison is not vacuous
    other = _lerobot_chunk(adapter, observation, noise + 1.0)
    assert (other - theirs).abs().max() > 1e-2


class RecordPhysical(SamplerCallback):
    """Records what a barrier would see: the chunk in physical units, each step and at the end."""

    def __init__(self) -> None:
        self.per_step: list[torch.Tensor] = []
        self.final: torch.Tensor | None = None

    def on_velocity(self, ctx: StepContext) -> None:
        self.per_step.append(ctx.action_space.to_physical(ctx.z))

    def on_sample_end(self, ctx: StepContext) -> None:
        self.final = ctx.action_space.to_physical(ctx.z)


@pytest.mark.parametrize("kind", KINDS)
def test_callbacks_see_lerobot_unnormalised_actions(kind, adapters, observation):
    adapter = adapters[kind]
    noise = torch.randn(2, *adapter.chunk_shape, generator=torch.Generator().manual_seed(3))
    recorder = RecordPhysical()
    physical, _ = adapter.sample(observation, [recorder], noise=noise.clone())
    theirs = adapter.postprocessor(
        _lerobot_chunk(adapter, observation, noise)
    )  # LeRobot unnormalise
    assert recorder.final.shape == (2, CHUNK, ACTION_DIM)  # padding dropped
    assert len(recorder.per_step) == adapter.num_steps
    # 1e-5 relative to the action scale (tens of "degrees")
    torch.testing.assert_close(recorder.final, theirs, atol=1e-4, rtol=1e-5)
    torch.testing.assert_close(physical, theirs, atol=1e-4, rtol=1e-5)


def test_action_space_inverts_each_normalisation_mode(tiny_policies, tokenizer):
    """Every mode: to_physical is LeRobot's unnormaliser, from_physical its normaliser."""
    from lerobot.configs import NormalizationMode
    from lerobot_test_data import make_stats

    from barrierflow.policies.lerobot import action_space_of, make_processors

    policy = tiny_policies["pi0"]
    z = torch.randn(2, CHUNK, 32, generator=torch.Generator().manual_seed(5))
    original = dict(policy.config.normalization_mapping)
    try:
        for mode in ("MEAN_STD", "MIN_MAX", "QUANTILES"):
            policy.config.normalization_mapping = {**original, "ACTION": NormalizationMode(mode)}
            pre, post = make_processors(policy, make_stats(), tokenizer)
            space = action_space_of(policy, post)
            theirs = post(z[..., :ACTION_DIM].clone())
            torch.testing.assert_close(space.to_physical(z), theirs, atol=1e-4, rtol=1e-6)
            normalised = pre(
                {
                    "action": theirs,
                    "observation.state": torch.zeros(2, 4),
                    "observation.images.cam": torch.zeros(2, 3, 32, 32),
                    "task": ["a", "b"],
                }
            )
            torch.testing.assert_close(
                space.from_physical(theirs)[..., :ACTION_DIM],
                normalised["action"],
                atol=1e-5,
                rtol=1e-5,
            )
    finally:
        policy.config.normalization_mapping = original


def test_missing_stats_fail_loudly(tiny_policies, tokenizer):
    from barrierflow.policies import from_lerobot

    with pytest.raises(ValueError, match="stats"):
        from_lerobot(tiny_policies["pi0"], tokenizer=tokenizer)
