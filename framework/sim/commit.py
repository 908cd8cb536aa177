"""Episode commits: a collected dataset that survives ``kill -9`` at any moment.

After every saved episode ``collect`` finalises the dataset (parquet footers written) and
replaces ``meta/barrierflow_collect.json`` atomically with a commit record: the next seed,
the recipe name, the size of every episode file, and copies of the metadata files LeRobot
rewrites in place (``info.json``, ``stats.json``, ``tasks.parquet``). A process killed while
it saves leaves files the record does not list; :func:`rollback` restores the last commit,
so at most the episode in progress is lost.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
from pathlib import Path
from typing import Any

from barrierflow.training.lerobot_data import PROGRESS_FILE, DatasetDamagedError, episode_files, read_json_file

#: metadata files LeRobot rewrites in place after every episode (not atomically)
REWRITTEN = ("meta/info.json", "meta/stats.json", "meta/tasks.parquet")


def read_progress(root: Path) -> dict[str, Any]:
    """The progress/commit record of ``root`` (empty when there is none)."""
    path = Path(root) / PROGRESS_FILE
    return read_json_file(path, "collection progress") if path.is_file() else {}


def write_commit(root: Path, next_seed: int, recipe: str, episodes: int) -> None:
    """Record the finalised dataset at ``root`` as the state to come back to."""
    root = Path(root)
    saved = {}
    for rel in REWRITTEN:
        f = root / rel
        saved[rel] = base64.b64encode(f.read_bytes()).decode() if f.is_file() else None
    record = {
        "next_seed": next_seed,
        "recipe": recipe,
        "commit": {"episodes": episodes, "files": episode_files(root), "saved": saved},
    }
    write_progress(root, record)


def write_progress(root: Path, record: dict[str, Any]) -> None:
    """Replace the progress record atomically."""
    path = Path(root) / PROGRESS_FILE
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(record))
    os.replace(tmp, path)


def rollback(root: Path) -> list[str]:
    """Bring ``root`` back to its last commit; returns what was removed or restored.

    Episode files the commit does not list are removed (the interrupted episode), the
    rewritten metadata is restored, and LeRobot's image staging folder is cleared. A listed
    file that is missing or changed size is damage no commit can undo: DatasetDamagedError.
    """
    root = Path(root)
    commit = read_progress(root).get("commit")
    if commit is None:
        return []
    now = episode_files(root)
    for rel, size in commit["files"].items():
        if now.get(rel) != size:
            state = "is missing" if rel not in now else f"has {now[rel]} bytes, {size} at the last commit"
            raise DatasetDamagedError(
                f"dataset {str(root)!r}: committed file {rel!r} {state}; the dataset cannot be repaired "
                "(collect again, overwriting it)"
            )
    changed = []
    for rel in sorted(set(now) - set(commit["files"])):
        (root / rel).unlink()
        changed.append(f"removed {rel}")
    for rel, data in commit["saved"].items():
        f = root / rel
        blob = None if data is None else base64.b64decode(data)
        if blob is None:
            if f.exists():
                f.unlink()
                changed.append(f"removed {rel}")
        elif not f.is_file() or f.read_bytes() != blob:
            tmp = f.with_name(f.name + ".tmp")
            tmp.write_bytes(blob)
            os.replace(tmp, f)
            changed.append(f"restored {rel}")
    if (root / "images").exists():
        shutil.rmtree(root / "images")
        changed.append("removed images/ (frames of the interrupted episode)")
    return changed
