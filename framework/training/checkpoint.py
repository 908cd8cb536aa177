"""Checkpoints: safetensors + JSON in ``step_XXXXXX/`` directories, written atomically.

Layout of one checkpoint directory::

    model.safetensors      module.state_dict()
    optimizer.safetensors  optimizer + scheduler tensors (AdamW moments, step counters)
    rng.safetensors        torch/Python/NumPy RNG state of every rank ("rank<r>.<name>")
    state.json             step, optimizer/scheduler structure, module hparams, trainer info

A weights-only checkpoint (``"weights_only": true`` in ``state.json``, written by
:mod:`barrierflow.training.export`) holds only ``model.safetensors`` and ``state.json``: it
samples and evaluates like the run it came from but cannot resume training.

Everything is written into a hidden ``.tmp-…`` sibling and moved in place with one
``os.replace``, so a crash never leaves a partial ``step_*`` directory. A checkpoint damaged
later (a truncated or emptied file) is skipped by :func:`latest_checkpoint` with a warning
naming it, so resuming and evaluation fall back to the newest valid one. Loading reads
safetensors and JSON only; nothing is unpickled.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import struct
import warnings
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import load_file, save_file

from barrierflow.training.lerobot_data import read_json_file
from barrierflow.training.serialize import join_tensors, split_tensors

FORMAT = 1
TENSOR_FILES = ("model.safetensors", "optimizer.safetensors", "rng.safetensors")
_STEP_DIR = re.compile(r"^step_(\d+)$")


def step_dir_name(step: int) -> str:
    """Directory name of the checkpoint after ``step`` optimizer steps."""
    return f"step_{step:06d}"


def list_checkpoints(root: Path) -> list[Path]:
    """Complete checkpoint directories under ``root``, oldest first."""
    if not root.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in root.iterdir() if (m := _STEP_DIR.match(p.name))]
    return [p for _, p in sorted(found) if (p / "state.json").is_file()]


def checkpoint_problem(path: Path) -> str | None:
    """Why the checkpoint directory ``path`` cannot be loaded (None when it can): an invalid
    ``state.json``, or a safetensors file that is missing, truncated or has a bad header (a
    weights-only checkpoint needs only ``model.safetensors``)."""
    path = Path(path)
    try:
        state = read_json_file(path / "state.json", "checkpoint state")
    except ValueError as err:
        return str(err)
    if not isinstance(state, dict) or "step" not in state:
        return f"{str(path / 'state.json')!r}: no 'step'"
    for name in tensor_files(state):
        problem = safetensors_problem(path / name)
        if problem:
            return problem
    return None


def tensor_files(state: dict[str, Any]) -> tuple[str, ...]:
    """The safetensors files a checkpoint with this ``state.json`` holds."""
    return TENSOR_FILES[:1] if state.get("weights_only") else TENSOR_FILES


def require_training_state(path: Path, state: dict[str, Any]) -> None:
    """Raise a ValueError unless checkpoint ``path`` can resume training (a weights-only one
    has no optimizer, scheduler or RNG state)."""
    if state.get("weights_only"):
        raise ValueError(
            f"checkpoint {str(path)!r} is weights-only (made by `barrierflow export`): it has no optimizer "
            "state to resume from; resume the original run directory, or train a new --out"
        )


def safetensors_problem(file: Path) -> str | None:
    """Why ``file`` is not a complete safetensors file (None when its header and size agree)."""
    try:
        with open(file, "rb") as f:
            head = f.read(8)
            if len(head) < 8:
                return f"{str(file)!r}: truncated ({len(head)} bytes)"
            (n,) = struct.unpack("<Q", head)
            header = json.loads(f.read(n)) if n < 100_000_000 else None
        if not isinstance(header, dict):
            return f"{str(file)!r}: invalid header"
        end = max((v["data_offsets"][1] for k, v in header.items() if k != "__metadata__"), default=0)
    except FileNotFoundError:
        return f"{str(file)!r}: missing"
    except (ValueError, KeyError, TypeError, IndexError):
        return f"{str(file)!r}: invalid header (truncated or corrupt)"
    size = file.stat().st_size
    if size != 8 + n + end:
        return f"{str(file)!r}: {size} bytes, the header describes {8 + n + end} (truncated?)"
    return None


def latest_checkpoint(path: Path) -> Path | None:
    """``path`` itself when it is a checkpoint, else the newest valid one under it (or its
    ``checkpoints/`` folder), warning about each damaged newer one it skips; None when there
    is none."""
    path = Path(path)
    if (path / "state.json").is_file():
        return path
    for root in (path / "checkpoints", path):
        found = list_checkpoints(root)
        for candidate in reversed(found):
            problem = checkpoint_problem(candidate)
            if problem is None:
                return candidate
            warnings.warn(f"skipping damaged checkpoint {str(candidate)!r}: {problem}", stacklevel=2)
        if found:
            raise ValueError(f"{str(root)!r}: every checkpoint is damaged (see the warnings above)")
    return None


def save_checkpoint(
    root: Path,
    step: int,
    module: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: Any,
    rng: dict[str, torch.Tensor],
    extra: dict[str, Any] | None = None,
    keep: int | None = None,
) -> Path:
    """Write checkpoint ``root/step_XXXXXX`` atomically; keep only the newest ``keep``."""
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    final = root / step_dir_name(step)
    tmp = root / f".tmp-{final.name}-{os.getpid()}"
    try:
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        model = {k: v.detach().cpu().contiguous().clone() for k, v in module.state_dict().items()}
        save_file(model, str(tmp / "model.safetensors"))
        opt_tensors: dict[str, torch.Tensor] = {}
        opt_json = split_tensors(optimizer.state_dict(), opt_tensors, "optimizer")
        sched_json = None
        if scheduler is not None:
            sched_json = split_tensors(scheduler.state_dict(), opt_tensors, "scheduler")
        save_file(opt_tensors, str(tmp / "optimizer.safetensors"))
        save_file({k: v.contiguous() for k, v in rng.items()}, str(tmp / "rng.safetensors"))
        state = {
            "format": FORMAT,
            "step": step,
            "optimizer": opt_json,
            "scheduler": sched_json,
            **(extra or {}),
        }
        _write_json(tmp / "state.json", state)
        share_like_json(tmp)
        if final.exists():  # re-saving the same step (e.g. after a resume): swap atomically
            old = root / f".old-{final.name}-{os.getpid()}"
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if keep:
        for old in list_checkpoints(root)[:-keep]:
            shutil.rmtree(old, ignore_errors=True)
    return final


def read_state(path: Path) -> dict[str, Any]:
    """The ``state.json`` of a checkpoint directory."""
    file = Path(path) / "state.json"
    if not file.is_file():
        raise ValueError(f"checkpoint {str(path)!r}: no state.json (not a complete checkpoint)")
    return read_json_file(file, "checkpoint state")


def load_model(path: Path, module: torch.nn.Module, strict: bool = True) -> None:
    """Load ``model.safetensors`` of checkpoint ``path`` into ``module``."""
    tensors = _load_tensors(Path(path) / "model.safetensors")
    missing, unexpected = module.load_state_dict(tensors, strict=False)
    if strict and (missing or unexpected):
        raise ValueError(
            f"checkpoint {str(path)!r} does not match {type(module).__name__}: "
            f"missing keys {missing[:5]}, unexpected keys {unexpected[:5]}"
        )


def load_checkpoint(
    path: Path, module: torch.nn.Module, optimizer: torch.optim.Optimizer | None, scheduler: Any
) -> tuple[dict[str, Any], dict[str, torch.Tensor]]:
    """Restore module, optimizer and scheduler; returns ``(state.json, rng tensors)``."""
    path = Path(path)
    state = read_state(path)
    if state.get("format") != FORMAT:
        got = state.get("format")
        raise ValueError(f"checkpoint {str(path)!r}: format {got}, expected {FORMAT}")
    require_training_state(path, state)
    load_model(path, module)
    tensors = _load_tensors(path / "optimizer.safetensors")
    if optimizer is not None:
        optimizer.load_state_dict(join_tensors(state["optimizer"], tensors))
    if scheduler is not None and state.get("scheduler") is not None:
        scheduler.load_state_dict(join_tensors(state["scheduler"], tensors))
    return state, _load_tensors(path / "rng.safetensors")


def _load_tensors(file: Path) -> dict[str, torch.Tensor]:
    """``load_file`` with a damaged file reported by name (ValueError, not SafetensorError)."""
    problem = safetensors_problem(file)
    if problem:
        raise ValueError(f"checkpoint file {problem}")
    return load_file(str(file))


def share_like_json(folder: Path) -> None:
    """safetensors writes its files mode 0600: give them the mode a new JSON file gets."""
    mode = (folder / "state.json").stat().st_mode & 0o777
    for file in folder.glob("*.safetensors"):
        os.chmod(file, mode)


def check_writable(path: Path, flag: str) -> None:
    """Raise a ValueError naming ``flag`` unless ``path`` is, or can be made as, a writable
    directory (checked before any long work, so results are never discarded at the end)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {str(path)!r}: exists and is not a directory")
    probe = path
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(f"{flag} {str(path)!r}: {str(probe)!r} is not a writable directory")


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` through a temporary file and ``os.replace``."""
    _write_json(Path(path), data)
