"""The one sampler loop: Euler integration of a flow, with safety callbacks at each step."""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import torch

from barrierflow.flow.action_space import ActionSpace
from barrierflow.flow.callbacks import SamplerCallback, StepContext
from barrierflow.flow.trace import SampleTrace

if TYPE_CHECKING:
    from barrierflow.kinematics import Kinematics

Noise = Callable[[tuple[int, ...], torch.Generator | None, torch.dtype, torch.device], torch.Tensor]


@runtime_checkable
class FlowPolicy(Protocol):
    """What the Sampler needs from a policy: condition once, then ``v(z, τ)`` many times."""

    chunk_shape: tuple[int, int]
    action_space: ActionSpace

    def condition(self, observation: Any) -> Any:
        """Encode the observation once per chunk (e.g. a prefix KV cache)."""

    def velocity(self, z: torch.Tensor, tau: torch.Tensor, condition: Any) -> torch.Tensor:
        """Canonical velocity at ``z`` (B, H, n) and times ``tau`` (B,)."""


def gaussian_noise(
    shape: tuple[int, ...], generator: torch.Generator | None, dtype: torch.dtype, device: torch.device
) -> torch.Tensor:
    """Standard normal noise, the τ = 0 distribution of π0 and SmolVLA."""
    return torch.randn(shape, generator=generator, dtype=dtype, device=device)


def check_finite(x: torch.Tensor, name: str) -> None:
    """Raise a ValueError naming ``name`` when ``x`` holds NaN or inf.

    Off the CPU the check is an asynchronous device assertion: no host sync per denoising step.
    """
    if x.device.type != "cpu":
        torch._assert_async(torch.isfinite(x).all(), f"{name}: non-finite values (NaN or inf)")
        return
    # NaN and inf carry into the sum, so a finite sum clears every entry in one reduction (a third of the
    # elementwise test's time); only a non-finite sum, or finite entries whose sum overflows, counts them.
    if not math.isfinite(float(x.sum())) and not bool(torch.isfinite(x).all()):
        bad = int((~torch.isfinite(x)).sum())
        raise ValueError(f"{name}: {bad} non-finite values (NaN or inf) in a tensor of shape {tuple(x.shape)}")


class Sampler:
    """Euler sampler ``z ← z + (v + δ)Δτ`` over ``steps`` uniform steps from τ = 0 to 1.

    ``velocity`` is a :class:`FlowPolicy` or a callable ``v(z, tau, condition)`` in the
    canonical convention (wrap LeRobot-style velocities with
    :func:`barrierflow.flow.flip_time`). ``callbacks`` run in order at every step and may
    correct the velocity; see :class:`SamplerCallback`.
    """

    def __init__(
        self,
        velocity: FlowPolicy | Callable[[torch.Tensor, torch.Tensor, Any], torch.Tensor],
        steps: int,
        callbacks: Sequence[SamplerCallback] = (),
        noise: Noise | None = None,
        kinematics: Kinematics | None = None,
        action_space: ActionSpace | None = None,
        chunk_shape: tuple[int, int] | None = None,
    ) -> None:
        if isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 1:
            raise ValueError(f"steps={steps!r}: expected a positive integer number of Euler steps")
        steps = int(steps)  # numpy integers are valid step counts
        for i, cb in enumerate(callbacks):
            if not isinstance(cb, SamplerCallback):
                raise ValueError(f"callbacks[{i}]: expected a SamplerCallback, got {type(cb).__name__}")
        self.policy = velocity if isinstance(velocity, FlowPolicy) else None
        if self.policy is None and not callable(velocity):
            raise ValueError(f"velocity: expected a FlowPolicy or a callable, got {type(velocity).__name__}")
        self._velocity = self.policy.velocity if self.policy is not None else velocity
        self.steps = steps
        self.callbacks = list(callbacks)
        self.noise = noise or gaussian_noise
        self.kinematics = kinematics
        self.action_space = action_space or (self.policy.action_space if self.policy else None)
        self.chunk_shape = chunk_shape or (self.policy.chunk_shape if self.policy else None)

    def sample(
        self,
        batch_size: int | None = None,
        observation: Any = None,
        condition: Any = None,
        z0: torch.Tensor | None = None,
        generator: torch.Generator | None = None,
        robot_state: torch.Tensor | None = None,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
    ) -> tuple[torch.Tensor, SampleTrace]:
        """Integrate from noise ``z0`` (drawn when None) to a chunk; returns ``(chunk, trace)``.

        With a policy, ``condition`` defaults to ``policy.condition(observation)``.
        """
        z = self._initial_noise(batch_size, z0, generator, dtype, device)
        if self.policy is not None and condition is None:
            condition = self.policy.condition(observation)
        action_space = self.action_space or ActionSpace.identity(z.shape[-1])
        if robot_state is not None:
            if robot_state.shape != (z.shape[0], action_space.dim):
                raise ValueError(
                    f"robot_state: expected shape {(z.shape[0], action_space.dim)}, got {tuple(robot_state.shape)}"
                )
            check_finite(robot_state, "robot_state")
        trace = SampleTrace()
        dtau = 1.0 / self.steps
        ctx = StepContext(
            step=0, num_steps=self.steps, tau=0.0, dtau=dtau, z=z, v=torch.zeros_like(z),
            v_model=torch.zeros_like(z), condition=condition, observation=observation,
            action_space=action_space, kinematics=self.kinematics, robot_state=robot_state,
            trace=trace,
        )
        for cb in self.callbacks:
            cb.on_sample_start(ctx)
        for k in range(self.steps):
            tau = k * dtau
            trace.begin_step(k, tau)
            tau_b = torch.full((z.shape[0],), tau, dtype=torch.float64, device=z.device).to(z.dtype)
            v = self._velocity(z, tau_b, condition)
            if not isinstance(v, torch.Tensor) or v.shape != z.shape:
                got = tuple(v.shape) if isinstance(v, torch.Tensor) else type(v).__name__
                raise ValueError(f"v: the velocity must have the shape of z {tuple(z.shape)}, got {got}")
            check_finite(v, "v")
            ctx.step, ctx.tau, ctx.z, ctx.v, ctx.v_model, ctx.z_next = k, tau, z, v, v, None
            for cb in self.callbacks:
                delta = cb.on_velocity(ctx)
                if delta is None:
                    continue
                if delta.shape != z.shape:
                    raise ValueError(
                        f"{type(cb).__name__}.on_velocity: correction shape {tuple(delta.shape)} != z {tuple(z.shape)}"
                    )
                check_finite(delta, f"{type(cb).__name__} correction")
                ctx.v = ctx.v + delta
            trace.log("delta_norm", (ctx.v - v).flatten(1).norm(dim=1))
            ctx.z_next = z + ctx.v * dtau
            for cb in self.callbacks:
                cb.on_step_end(ctx)
            z = ctx.z_next
        ctx.step, ctx.tau, ctx.z, ctx.z_next = self.steps, 1.0, z, None
        for cb in self.callbacks:
            cb.on_sample_end(ctx)
        return z, trace

    def _initial_noise(
        self,
        batch_size: int | None,
        z0: torch.Tensor | None,
        generator: torch.Generator | None,
        dtype: torch.dtype,
        device: torch.device | str,
    ) -> torch.Tensor:
        if z0 is not None:
            if z0.dim() != 3:
                raise ValueError(f"z0: expected shape (B, H, n), got {tuple(z0.shape)}")
            if self.chunk_shape is not None and tuple(z0.shape[1:]) != tuple(self.chunk_shape):
                raise ValueError(f"z0: expected chunk shape {tuple(self.chunk_shape)}, got {tuple(z0.shape[1:])}")
            if batch_size is not None and z0.shape[0] != batch_size:
                raise ValueError(f"batch_size={batch_size} disagrees with z0's batch {z0.shape[0]}")
            check_finite(z0, "z0")
            return z0
        if self.chunk_shape is None:
            raise ValueError("z0: required when the Sampler has no chunk_shape (pass z0 or chunk_shape=)")
        if isinstance(batch_size, bool) or not isinstance(batch_size, numbers.Integral) or batch_size < 1:
            raise ValueError(f"batch_size={batch_size!r}: expected a positive integer (or pass z0)")
        shape = (int(batch_size), *self.chunk_shape)
        z = self.noise(shape, generator, dtype, torch.device(device))
        if tuple(z.shape) != shape:
            raise ValueError(f"noise: returned shape {tuple(z.shape)}, expected {shape}")
        return z
