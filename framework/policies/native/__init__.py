"""barrierflow's native flow-matching VLA (``policy: native``): small, trains on a CPU."""

from barrierflow.policies.native.model import NativePolicy
from barrierflow.policies.native.module import (
    NativePolicyModule,
    load_native_policy,
    spec_from_dataset,
)

__all__ = ["NativePolicy", "NativePolicyModule", "load_native_policy", "spec_from_dataset"]
