"""Weights-only copies of ``barrierflow fit`` runs for shipping: what ``barrierflow export`` calls.

An export is a run directory that evaluates like the run it came from (LeRobot's
``pretrained_model/`` without its ``training_state/``)::

    config.json, summary.json      copied from the run (summary.json when present)
    checkpoints/step_XXXXXX/
        model.safetensors          only the tensors the sampling policy uses (the policy type's
                                   ``export``, e.g. the native policy's EMA weights when on)
        state.json                 the run's state without optimizer/scheduler entries, plus
                                   ``"weights_only": true`` and ``"source_step"``

It has no optimizer moments or RNG state, so it cannot resume training. The folder is built in
a hidden sibling of ``--out`` and renamed into place, so an error or Ctrl-C never leaves a
partial export, and ``force`` replaces an existing one in one swap.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file

from barrierflow.config.policy import policy_config_from_dict, policy_type
from barrierflow.training import checkpoint as ckpt
from barrierflow.training.lerobot_data import read_json_file

COPIED = ("config.json", "summary.json")


def export_run(run: str | Path, out: str | Path, step: int | None = None, force: bool = False) -> dict[str, Any]:
    """Write the weights-only copy of ``run``'s newest valid checkpoint (or of ``step``) to ``out``.

    Args:
        run: a ``barrierflow fit`` run directory (``config.json`` + ``checkpoints/step_*/``).
        out: the export's directory; an existing one is refused unless ``force``.
        step: the checkpoint step to export (None: the newest valid one).
        force: replace an existing ``out`` (a run directory or an empty folder) atomically.

    Returns:
        ``{"out", "source", "step", "tensors", "bytes_before", "bytes_after"}``: the source
        checkpoint and the bytes of what it replaces (that checkpoint and the copied files)
        against the export's.
    """
    run, out = Path(run), Path(out)
    ptype = _exportable_type(run)
    source = _source_checkpoint(run, step)
    _check_out(out, run, force)
    state = ckpt.read_state(source)
    weights = ptype.sampling_weights(source)
    copied = [run / name for name in COPIED if (run / name).is_file()]
    tmp = out.parent / f".tmp-{out.name}-{os.getpid()}"
    try:
        if tmp.exists():
            shutil.rmtree(tmp)
        folder = tmp / "checkpoints" / ckpt.step_dir_name(int(state["step"]))
        folder.mkdir(parents=True)
        for file in copied:
            shutil.copyfile(file, tmp / file.name)
        save_file(weights, str(folder / "model.safetensors"))
        kept = {k: v for k, v in state.items() if k not in ("optimizer", "scheduler")}
        ckpt.write_json_atomic(folder / "state.json", {**kept, "weights_only": True, "source_step": state["step"]})
        ckpt.share_like_json(folder)
        _verify(ptype, folder, weights)
        _swap_in(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {
        "out": str(out),
        "source": str(source),
        "step": int(state["step"]),
        "tensors": len(weights),
        "bytes_before": sum(_size(f) for f in [*source.iterdir(), *copied]),
        "bytes_after": sum(_size(f) for f in out.rglob("*")),
    }


def _exportable_type(run: Path) -> Any:
    """The registered policy type of ``run``'s ``config.json``; refused when it has no export."""
    if not (run / "config.json").is_file():
        raise ValueError(f"RUN_DIR {str(run)!r}: no config.json; expected a `barrierflow fit` run directory")
    config = read_json_file(run / "config.json", "RUN_DIR: run config")
    ptype = policy_type(policy_config_from_dict(config.get("policy", {}) if isinstance(config, dict) else config).type)
    if ptype.export is None:
        raise ValueError(
            f"RUN_DIR {str(run)!r}: policy.type={ptype.name!r} has no weights-only export "
            "(its PolicyType declares none); ship its run directory as it is"
        )
    return ptype


def _source_checkpoint(run: Path, step: int | None) -> Path:
    """The checkpoint of ``run`` to export: ``step``'s (it must be intact), else the newest valid."""
    if step is None:
        try:
            found = ckpt.latest_checkpoint(run)
        except ValueError as err:
            raise ValueError(f"RUN_DIR {str(run)!r}: {err}") from None
        if found is None:
            raise ValueError(f"RUN_DIR {str(run)!r}: no checkpoint (expected checkpoints/step_*/ of `barrierflow fit`)")
        return found
    path = run / "checkpoints" / ckpt.step_dir_name(step)
    if not path.is_dir():
        steps = [p.name for p in ckpt.list_checkpoints(run / "checkpoints")]
        raise ValueError(f"--step {step}: no checkpoint {str(path)!r} (the run has {steps})")
    problem = ckpt.checkpoint_problem(path)
    if problem:
        raise ValueError(f"--step {step}: damaged checkpoint: {problem}")
    return path


def _check_out(out: Path, run: Path, force: bool) -> None:
    """Refuse an ``out`` that exists (without ``force``), is not a run, or holds ``run``."""
    if out.resolve() == run.resolve() or out.resolve() in run.resolve().parents:
        raise ValueError(f"--out {str(out)!r}: would replace RUN_DIR {str(run)!r} itself; export to another folder")
    if out.exists():
        if not force:
            raise ValueError(f"--out {str(out)!r} already exists; pass --force to replace it")
        if not out.is_dir() or (any(out.iterdir()) and not (out / "config.json").is_file()):
            raise ValueError(f"--force: {str(out)!r} is not a run directory (no config.json); refusing to replace it")
    ckpt.check_writable(out, "--out")


def _verify(ptype: Any, folder: Path, weights: dict[str, torch.Tensor]) -> None:
    """The written checkpoint loads back through the type's loader with exactly ``weights``."""
    problem = ckpt.checkpoint_problem(folder)
    if problem:
        raise ValueError(f"export: the written checkpoint is invalid: {problem}")
    loaded = ptype.sampling_weights(folder)
    if loaded.keys() != weights.keys() or not all(torch.equal(loaded[k], weights[k]) for k in weights):
        raise ValueError(f"export: {str(folder)!r} does not load back to the exported weights")


def _swap_in(tmp: Path, out: Path) -> None:
    """Rename ``tmp`` to ``out``; an existing ``out`` is moved aside first and deleted after."""
    if not out.exists():
        os.replace(tmp, out)
        return
    old = out.parent / f".old-{out.name}-{os.getpid()}"
    os.replace(out, old)
    try:
        os.replace(tmp, out)
    except BaseException:
        os.replace(old, out)
        raise
    shutil.rmtree(old, ignore_errors=True)


def _size(path: Path) -> int:
    return path.stat().st_size if path.is_file() else 0
