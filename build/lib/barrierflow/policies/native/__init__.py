"""barrierflow's native flow-matching VLA (``policy: native``): small, trains on a CPU.

Attributes are imported on first use (see :mod:`barrierflow.policies`)."""

import importlib
from typing import Any

_WHERE = {
    "NativePolicy": "barrierflow.policies.native.model",
    "NativePolicyModule": "barrierflow.policies.native.module",
    "load_native_policy": "barrierflow.policies.native.module",
    "spec_from_dataset": "barrierflow.policies.native.module",
}
__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
