"""The sampler loop, the action space and the time-convention adapter."""

import math
from types import SimpleNamespace

import pytest
import torch

from barrierflow.flow import ActionSpace, Sampler, SamplerCallback, flip_time


def test_euler_integration_matches_closed_form_of_a_linear_flow():
    target = torch.tensor([[1.0, -2.0]], dtype=torch.float64)

    def v(z, tau, c):  # rectified flow to a point: exact at τ = 1 with Euler too
        return (target - z) / (1 - tau.view(-1, 1, 1))

    z0 = torch.randn(3, 4, 2, dtype=torch.float64)
    z, trace = Sampler(v, 7).sample(z0=z0)
    assert torch.allclose(z, target.expand_as(z))
    taus = [r["tau"] for r in trace.steps]
    assert taus == pytest.approx([k / 7 for k in range(7)])


def test_flip_time_reproduces_a_lerobot_style_loop():
    """LeRobot: t from 1 to 0, x ← x + dt·u with dt = −1/n and u = noise − data."""
    data = torch.tensor([0.3, -0.7])

    def u(x, t, c):
        return (x - data) / t.view(-1, 1, 1)

    x = torch.randn(2, 5, 2, dtype=torch.float64)
    ours, _ = Sampler(flip_time(u), 10).sample(z0=x.clone())
    t = 1.0
    for _ in range(10):
        x = x - 0.1 * u(x, torch.full((2,), t, dtype=x.dtype), None)
        t -= 0.1
    assert torch.allclose(ours, x)


#: LeRobot-style action stats of 3 dimensions; the middle one has zero range in every mode (a joint that never moves)
STATS = {
    "mean": [1.0, -2.0, 0.5], "std": [0.5, 0.0, 3.0], "min": [-1.0, 4.0, -9.0], "max": [3.0, 4.0, 9.0],
    "q01": [-0.5, 4.0, -8.0], "q99": [2.5, 4.0, 7.0], "q10": [0.0, 4.0, -5.0], "q90": [2.0, 4.0, 6.0],
}


def lerobot_unnormaliser(mode):
    """LeRobot's own UnnormalizerProcessorStep for a 3-dimensional action in ``mode``."""
    from lerobot.configs.types import FeatureType, PolicyFeature
    from lerobot.processor import TransitionKey, UnnormalizerProcessorStep, create_transition

    step = UnnormalizerProcessorStep(
        features={"action": PolicyFeature(FeatureType.ACTION, (3,))},
        norm_map={FeatureType.ACTION: mode},
        stats={"action": {k: torch.tensor(v, dtype=torch.float64) for k, v in STATS.items()}},
    )
    return lambda z: step(create_transition(action=z.clone()))[TransitionKey.ACTION], step


@pytest.mark.parametrize("mode", ["IDENTITY", "MEAN_STD", "MIN_MAX", "QUANTILES", "QUANTILE10"])
def test_action_space_inverts_normalisation_and_padding(mode):
    """Both our inverses — ``ActionSpace.from_stats`` and the LeRobot adapter's ``action_space_of`` path
    (``inverse_affine``) — agree with LeRobot's own unnormaliser in every NormalizationMode, zero-range stats
    included, and drop/zero the padding (fails for a wrong scale/shift, a missing mode, or a zero-range
    dimension handled differently from LeRobot's ε rule)."""
    from lerobot.configs.types import FeatureType, NormalizationMode, PolicyFeature

    from barrierflow.policies.lerobot.processors import action_space_of

    unnormalise, step = lerobot_unnormaliser(NormalizationMode[mode])
    z = torch.randn(4, 3, 5, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    expected = unnormalise(z[..., :3])
    policy = SimpleNamespace(
        config=SimpleNamespace(output_features={"action": PolicyFeature(FeatureType.ACTION, (3,))}, max_action_dim=5)
    )
    adapter_space = action_space_of(policy, SimpleNamespace(steps=[step]))  # what from_lerobot uses
    for space in (ActionSpace.from_stats(mode, STATS, policy_dim=5), adapter_space):
        # LeRobot holds its stats in float32: agreement to float32 rounding
        torch.testing.assert_close(space.to_physical(z), expected, rtol=1e-6, atol=1e-12)
        q = space.to_physical(z)
        back = space.from_physical(q)
        assert back.shape == (4, 3, 5) and (back[..., 3:] == 0).all()
        torch.testing.assert_close(back[..., :3], z[..., :3])
    with pytest.raises(ValueError, match="scale"):
        ActionSpace([1.0, 0.0])


def test_bad_sampler_inputs():
    with pytest.raises(ValueError, match="steps"):
        Sampler(lambda z, t, c: z, 0)
    with pytest.raises(ValueError, match="callbacks"):
        Sampler(lambda z, t, c: z, 3, callbacks=[object()])
    s = Sampler(lambda z, t, c: z[:, :1], 3, chunk_shape=(4, 2))
    with pytest.raises(ValueError, match="shape of z"):
        s.sample(batch_size=2)
    with pytest.raises(ValueError, match="batch_size"):
        Sampler(lambda z, t, c: z, 3, chunk_shape=(4, 2)).sample()
    with pytest.raises(ValueError, match="z0"):
        Sampler(lambda z, t, c: z, 3).sample(z0=torch.zeros(4, 2))

    class Wrong(SamplerCallback):
        def on_velocity(self, ctx):
            return torch.zeros(1)

    with pytest.raises(ValueError, match="correction shape"):
        Sampler(lambda z, t, c: z, 3, callbacks=[Wrong()]).sample(z0=torch.zeros(1, 4, 2))


class _Correction(SamplerCallback):
    def __init__(self, value: float) -> None:
        self.value = value

    def on_velocity(self, ctx):
        delta = torch.zeros_like(ctx.v)
        delta[0, -1, -1] = self.value
        return delta


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_non_finite_velocity_or_correction_is_refused_by_name(bad):
    def velocity(z, tau, c):
        v = torch.zeros_like(z)
        v[0, 3, 1] = bad
        return v

    with pytest.raises(ValueError, match=r"^v: 1 non-finite"):
        Sampler(velocity, 4).sample(z0=torch.zeros(2, 5, 2))
    zero = lambda z, tau, c: torch.zeros_like(z)  # noqa: E731
    with pytest.raises(ValueError, match=r"^_Correction correction: 1 non-finite"):
        Sampler(zero, 4, callbacks=[_Correction(bad)]).sample(z0=torch.zeros(2, 5, 2))


def test_finite_values_whose_sum_overflows_are_finite():
    """The check sums first (NaN and inf carry into the sum); a sum that overflows must not reject finite values."""
    big = torch.finfo(torch.float32).max
    velocity = lambda z, tau, c: torch.full_like(z, big / 4)  # noqa: E731
    z, _ = Sampler(velocity, 4).sample(z0=torch.zeros(1, 5, 2))  # Σ v = 10 · max/4 overflows to inf
    assert torch.isfinite(z).all()
