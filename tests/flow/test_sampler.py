"""The sampler loop, the action space and the time-convention adapter."""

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


def test_action_space_inverts_normalisation_and_padding():
    stats = {"mean": [1.0, -2.0], "std": [0.5, 3.0], "q01": [0.0, -5.0], "q99": [2.0, 1.0]}
    for mode in ("MEAN_STD", "QUANTILES"):
        space = ActionSpace.from_stats(mode, stats, policy_dim=5)
        q = torch.randn(4, 3, 2, dtype=torch.float64)
        z = space.from_physical(q)
        assert z.shape == (4, 3, 5) and (z[..., 2:] == 0).all()
        assert torch.allclose(space.to_physical(z), q)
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
