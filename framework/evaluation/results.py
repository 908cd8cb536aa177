"""Result files of ``barrierflow eval``, valid at every moment of a run.

``episodes.jsonl``: one complete JSON record per finished episode (traces included), appended
and flushed as each episode ends. ``results.json``: the header, the summary rows and the
per-episode outcomes (no traces), rewritten through a temporary file and ``os.replace`` after
every episode, with ``"complete": false`` until the last one. A Ctrl-C or a crash therefore
leaves both files readable and holding every episode that finished.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Any

from barrierflow.evaluation.rollout import EpisodeResult
from barrierflow.evaluation.stats import summarize

TRACE_FIELDS = ("h", "tracking_error", "chunk_ms", "filter_ms")


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` through a temporary sibling and ``os.replace``."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def read_episodes(path: Path) -> list[EpisodeResult]:
    """Every complete record of an ``episodes.jsonl`` (a torn last line is skipped; an episode
    recorded twice, re-run after a resume, counts once)."""
    out: dict[tuple[str, int], EpisodeResult] = {}
    for line in Path(path).read_text().splitlines():
        try:
            episode = EpisodeResult.from_dict(json.loads(line))
        except (json.JSONDecodeError, TypeError):
            continue
        out[(episode.mode, episode.seed)] = episode
    return list(out.values())


def check_output(out_dir: Path, resume: bool, overwrite: bool) -> None:
    """Refuse to replace an earlier evaluation in ``out_dir`` unless ``overwrite`` (``resume`` continues it)."""
    if resume and overwrite:
        raise ValueError("--resume and --overwrite exclude each other")
    earlier = [p.name for p in (Path(out_dir) / "results.json", Path(out_dir) / "episodes.jsonl") if p.is_file()]
    if earlier and not (resume or overwrite):
        raise ValueError(
            f"--out {str(out_dir)!r} holds an earlier evaluation ({', '.join(earlier)}): continue it with --resume, "
            "replace it with --overwrite, or choose another --out"
        )


#: what an evaluation writes to its folder (``barrierflow eval``), all of it replaced by ``--overwrite``
EVALUATION_FILES = ("results.json", "episodes.jsonl", "eval.png", "traces.png", "videos", ".frames")


def clear_evaluation(out_dir: Path) -> None:
    """Remove an earlier evaluation's files from ``out_dir`` (nothing else there), so that ``--overwrite`` leaves
    no plot or video of it beside the new results."""
    for name in EVALUATION_FILES:
        path = Path(out_dir) / name
        if path.is_dir():
            shutil.rmtree(path)
        elif path.exists():
            path.unlink()


class ResultsWriter:
    """Streams episodes of one evaluation into ``out_dir`` (see the module docstring)."""

    def __init__(self, out_dir: Path, header: dict[str, Any], resume: bool = False) -> None:
        """Start afresh, or with ``resume`` keep the episodes of an earlier run of the same
        evaluation (same ``header``; anything else fails naming the differing key)."""
        self.out_dir = Path(out_dir)
        self.header = header
        self.jsonl = self.out_dir / "episodes.jsonl"
        self.results = self.out_dir / "results.json"
        self.episodes: list[EpisodeResult] = self._resumable() if resume else []
        self.out_dir.mkdir(parents=True, exist_ok=True)
        tmp = self.jsonl.with_name(f".{self.jsonl.name}.{os.getpid()}.tmp")
        tmp.write_text("".join(json.dumps(e.to_dict()) + "\n" for e in self.episodes))  # drops a torn line
        os.replace(tmp, self.jsonl)
        self._write(complete=False)

    def _resumable(self) -> list[EpisodeResult]:
        if not self.results.is_file() or not self.jsonl.is_file():
            raise ValueError(f"--resume: no earlier evaluation in {str(self.out_dir)!r} (results.json, episodes.jsonl)")
        from barrierflow.training.lerobot_data import read_json_file

        before = read_json_file(self.results, "--resume: earlier results")
        for key, value in self.header.items():
            if key not in ("workers", "batch") and before.get(key) != value:
                raise ValueError(
                    f"--resume: {str(self.results)!r} is another evaluation ({key}={before.get(key)!r}, now {value!r})"
                )
        return read_episodes(self.jsonl)

    def add(self, result: EpisodeResult) -> None:
        """Append one finished episode and refresh ``results.json``."""
        with self.jsonl.open("a") as f:
            f.write(json.dumps(result.to_dict()) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.episodes.append(result)
        self._write(complete=False)

    def finish(self, results: list[EpisodeResult]) -> list[dict[str, Any]]:
        """Final ``results.json`` with the episodes in seed order; returns the summary rows."""
        self.episodes = list(results)
        return self._write(complete=True)

    def _write(self, complete: bool) -> list[dict[str, Any]]:
        rows = summarize(self.episodes) if self.episodes else []
        outcomes = [{k: v for k, v in e.to_dict().items() if k not in TRACE_FIELDS} for e in self.episodes]
        write_json_atomic(
            self.results, {**self.header, "complete": complete, "rows": rows, "episodes": outcomes}
        )
        return rows
