"""Nested state dicts ↔ (JSON, flat tensors) so optimizer/scheduler/RNG state never pickles."""

from __future__ import annotations

import math
import random
from typing import Any

import numpy as np
import torch

_TENSOR, _TUPLE, _ITEMS = "__tensor__", "__tuple__", "__items__"


def split_tensors(obj: Any, tensors: dict[str, torch.Tensor], prefix: str) -> Any:
    """JSON-safe copy of ``obj``; tensors are moved into ``tensors`` under ``prefix``-keys."""
    if isinstance(obj, torch.Tensor):
        key = f"{prefix}"
        tensors[key] = obj.detach().cpu().contiguous().clone()
        return {_TENSOR: key}
    if isinstance(obj, dict):
        if all(isinstance(k, str) for k in obj):
            return {k: split_tensors(v, tensors, f"{prefix}.{k}") for k, v in obj.items()}
        return {_ITEMS: [[k, split_tensors(v, tensors, f"{prefix}.{k}")] for k, v in obj.items()]}
    if isinstance(obj, tuple):
        return {_TUPLE: [split_tensors(v, tensors, f"{prefix}.{i}") for i, v in enumerate(obj)]}
    if isinstance(obj, list):
        return [split_tensors(v, tensors, f"{prefix}.{i}") for i, v in enumerate(obj)]
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    raise TypeError(f"{prefix}: cannot serialise a {type(obj).__name__} without pickle")


def join_tensors(obj: Any, tensors: dict[str, torch.Tensor]) -> Any:
    """Inverse of :func:`split_tensors`."""
    if isinstance(obj, dict):
        if _TENSOR in obj:
            return tensors[obj[_TENSOR]]
        if _TUPLE in obj:
            return tuple(join_tensors(v, tensors) for v in obj[_TUPLE])
        if _ITEMS in obj:
            return {k: join_tensors(v, tensors) for k, v in obj[_ITEMS]}
        return {k: join_tensors(v, tensors) for k, v in obj.items()}
    if isinstance(obj, list):
        return [join_tensors(v, tensors) for v in obj]
    return obj


def rng_state() -> dict[str, torch.Tensor]:
    """torch (CPU and CUDA), Python and NumPy global RNG states as tensors."""
    py = random.getstate()
    npy = np.random.get_state(legacy=True)
    out = {
        "torch": torch.get_rng_state(),
        "python": torch.tensor([py[0], *py[1]], dtype=torch.int64),
        "python_gauss": torch.tensor([math.nan if py[2] is None else py[2]], dtype=torch.float64),
        "numpy_key": torch.from_numpy(npy[1].astype(np.int64)),
        "numpy_meta": torch.tensor([npy[2], npy[3]], dtype=torch.int64),
        "numpy_gauss": torch.tensor([npy[4]], dtype=torch.float64),
    }
    if torch.cuda.is_available():
        out["cuda"] = torch.cuda.get_rng_state()
    return out


def set_rng_state(state: dict[str, torch.Tensor]) -> None:
    """Restore what :func:`rng_state` captured."""
    torch.set_rng_state(state["torch"].to(torch.uint8))
    py = state["python"].tolist()
    gauss = float(state["python_gauss"][0])
    random.setstate((py[0], tuple(py[1:]), None if gauss != gauss else gauss))
    meta = state["numpy_meta"].tolist()
    key = state["numpy_key"].numpy().astype(np.uint32)
    np.random.set_state(("MT19937", key, meta[0], meta[1], float(state["numpy_gauss"][0])))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state(state["cuda"].to(torch.uint8))


def seed_everything(seed: int) -> None:
    """Seed torch, Python and NumPy global RNGs."""
    torch.manual_seed(seed)
    random.seed(seed)
    np.random.seed(seed % 2**32)
