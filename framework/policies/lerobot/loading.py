"""Loading LeRobot checkpoints that fail loudly, and saving them (safetensors + JSON only).

``PI0Policy.from_pretrained`` prints load errors and returns random weights. Our loader
builds the architecture from ``config.json``, compares the keys of ``model.safetensors``
with the model's ``state_dict`` and raises :class:`CheckpointMismatchError` on any
missing or unexpected key (or wrong shape). A local directory always works; a hub id
needs network (download it elsewhere, ``hf download ID --local-dir DIR``, pass DIR).
"""

from __future__ import annotations

import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from barrierflow.policies.lerobot.adapter import adapter_class
from barrierflow.policies.lerobot.tiny import build_policy, tiny_spec_of, write_tiny_marker

WEIGHTS_FILE = "model.safetensors"
TOKENIZER_DIR = "tokenizer"


class CheckpointMismatchError(RuntimeError):
    """A checkpoint's tensors do not match the architecture its config describes."""


def resolve_pretrained(path_or_repo_id: str | Path, revision: str | None = None) -> Path:
    """A local directory as is; a hub id through ``snapshot_download`` (needs network)."""
    path = Path(path_or_repo_id).expanduser()
    if path.is_dir():
        return path
    text = str(path_or_repo_id)
    if path.exists() or text.startswith((".", "/", "~")) or text.count("/") != 1:
        raise FileNotFoundError(f"{text!r}: not a directory with config.json and {WEIGHTS_FILE}")
    from huggingface_hub import snapshot_download

    try:
        return Path(
            snapshot_download(
                text, revision=revision, allow_patterns=["*.json", "*.safetensors", "*.md"]
            )
        )
    except Exception as err:
        raise FileNotFoundError(
            f"{text!r}: not a local directory and the hub download failed ({type(err).__name__}: "
            f"{err}). Hub ids need network; download it where you have network "
            f"(`hf download {text} --local-dir DIR`) and pass DIR"
        ) from err


def _alias_groups(model: torch.nn.Module) -> dict[str, set[str]]:
    """Keys of the state_dict that share storage (tied weights are saved once)."""
    by_storage: dict[tuple[int, tuple[int, ...]], set[str]] = {}
    for key, tensor in model.state_dict(keep_vars=True).items():
        by_storage.setdefault((tensor.data_ptr(), tuple(tensor.shape)), set()).add(key)
    return {key: group for group in by_storage.values() for key in group}


def check_state_dict(
    model: torch.nn.Module, state: Mapping[str, torch.Tensor], source: str
) -> None:
    """Raise :class:`CheckpointMismatchError` unless ``state`` covers ``model`` exactly."""
    expected = model.state_dict()
    aliases = _alias_groups(model)
    missing = sorted(k for k in expected if k not in state and not aliases[k] & state.keys())
    unexpected = sorted(k for k in state if k not in expected)
    wrong = sorted(
        k for k in state if k in expected and tuple(state[k].shape) != tuple(expected[k].shape)
    )
    if not (missing or unexpected or wrong):
        return

    def show(keys: list[str]) -> str:
        return ", ".join(keys[:3]) + (f", … ({len(keys)} in all)" if len(keys) > 3 else "")

    parts = [
        f"{len(missing)} missing keys ({show(missing)})" if missing else "",
        f"{len(unexpected)} unexpected keys ({show(unexpected)})" if unexpected else "",
        f"{len(wrong)} keys with wrong shapes ({show(wrong)})" if wrong else "",
    ]
    raise CheckpointMismatchError(
        f"{source}: the weights do not match the {type(model).__name__} its config.json describes: "
        + "; ".join(p for p in parts if p)
        + ". LeRobot's from_pretrained would have returned random weights here; check that the "
        "checkpoint was saved from this policy type and size (config.json next to it)."
    )


def _remap_keys(policy: Any, state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """π0/π0.5 (openpi-converted) keys: LeRobot's own fixes, then the ``model.`` prefix."""
    fix = getattr(policy, "_fix_pytorch_state_dict_keys", None)
    if fix is None:
        return state
    state = fix(state, policy.config)
    return {k if k.startswith("model.") else f"model.{k}": v for k, v in state.items()}


def read_pretrained_config(directory: str | Path) -> Any:
    """LeRobot's ``PreTrainedConfig.from_pretrained`` of a local ``directory``, leaving nothing behind: it writes
    the parsed config to a temp file it never deletes, so the call gets a temp folder of ours, removed after."""
    from lerobot.configs.policies import PreTrainedConfig

    with tempfile.TemporaryDirectory(prefix="barrierflow_config_") as scratch:
        previous, tempfile.tempdir = tempfile.tempdir, scratch
        try:
            return PreTrainedConfig.from_pretrained(str(directory))
        finally:
            tempfile.tempdir = previous


def load_lerobot_policy(
    path_or_repo_id: str | Path,
    type: str | None = None,
    *,
    device: str = "cpu",
    revision: str | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> Any:
    """Build a LeRobot flow policy (π0, π0.5, SmolVLA, …) from ``config.json``; load ``model.safetensors``, verified."""
    from safetensors.torch import load_file

    directory = resolve_pretrained(path_or_repo_id, revision)
    config = read_pretrained_config(directory)
    if type is not None and config.type != type:
        raise ValueError(f"{directory}: config.json says type={config.type!r}, expected {type!r}")
    adapter = adapter_class(config.type, str(directory))
    for key, value in (overrides or {}).items():  # e.g. chunk_size, train_expert_only
        if not hasattr(config, key):
            raise ValueError(f"overrides: {type(config).__name__} has no field {key!r}")
        setattr(config, key, value)
    config.device = device
    spec = tiny_spec_of(directory)
    adapter.prepare_config(config, directory, spec)
    weights = directory / WEIGHTS_FILE
    if not weights.is_file():
        raise FileNotFoundError(f"{directory}: no {WEIGHTS_FILE} (safetensors only; never pickles)")
    policy = build_policy(config, spec)
    state = _remap_keys(policy, load_file(str(weights)))
    check_state_dict(policy, state, str(weights))
    policy.load_state_dict(state, strict=False)  # exact coverage checked above; tied keys alias
    return policy.to(device).eval()


def save_lerobot_policy(
    policy: Any,
    directory: str | Path,
    preprocessor: Any = None,
    postprocessor: Any = None,
    tokenizer: Any = None,
) -> Path:
    """Write ``config.json``, ``model.safetensors`` (+ processors, tokenizer, tiny spec)."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(str(directory))
    for pipeline in (preprocessor, postprocessor):
        if pipeline is not None:
            pipeline.save_pretrained(str(directory))
    if tokenizer is not None:
        tokenizer.save_pretrained(str(directory / TOKENIZER_DIR))
    write_tiny_marker(policy, directory)
    return directory


def saved_tokenizer(directory: str | Path) -> Any:
    """The tokenizer saved next to a policy (``tokenizer/``), or None."""
    path = Path(directory) / TOKENIZER_DIR
    if not path.is_dir():
        return None
    from transformers import AutoTokenizer

    return AutoTokenizer.from_pretrained(str(path))
