"""The sampler and its callback API (canonical convention: τ = 0 noise → τ = 1 data)."""

from barrierflow.flow.action_space import ActionSpace
from barrierflow.flow.callbacks import SamplerCallback, StepContext
from barrierflow.flow.conventions import flip_time, tau_to_lerobot_time
from barrierflow.flow.queue import ActionFilter, ActionQueue
from barrierflow.flow.sampler import FlowPolicy, Sampler, check_finite, gaussian_noise
from barrierflow.flow.trace import SampleTrace

__all__ = [
    "ActionFilter",
    "ActionQueue",
    "ActionSpace",
    "FlowPolicy",
    "SampleTrace",
    "Sampler",
    "SamplerCallback",
    "StepContext",
    "check_finite",
    "flip_time",
    "gaussian_noise",
    "tau_to_lerobot_time",
]
