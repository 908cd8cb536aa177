"""MCAP logging without wandb: JSON-schema channels that Foxglove opens and plots.

Topics: ``/config`` (the resolved recipe), ``/train`` and ``/val`` (scalars per step),
``/events`` (fit start/end, checkpoints), ``/sampler/trace`` (per-step CBF-FM traces),
``/rollout/joints`` (joint trajectories, one message per time step). Every message
carries ``step``; log time is wall-clock ns (rollouts use their own sim time).

Crash safety: the writer closes its chunk and flushes the file on every event and at least
every ``flush_every_s`` seconds, so a process killed with ``kill -9`` leaves a log that
:func:`read_messages` reads up to the last flush (the summary section is missing then).
"""

from __future__ import annotations

import json
import math
import struct
import time
from pathlib import Path
from typing import Any

from mcap.writer import Writer

_SCHEMAS: dict[str, dict[str, Any]] = {
    "/config": {"type": "object", "properties": {"config": {"type": "object"}}},
    "/events": {
        "type": "object",
        "properties": {"event": {"type": "string"}, "data": {"type": "object"}},
    },
    "/sampler/trace": {
        "type": "object",
        "properties": {
            "step": {"type": "integer"},
            "denoise_step": {"type": "integer"},
            "tau": {"type": "number"},
            "values": {"type": "object"},
        },
    },
    "/rollout/joints": {
        "type": "object",
        "properties": {
            "episode": {"type": "integer"},
            "t": {"type": "number"},
            "joints": {"type": "object"},
        },
    },
}


def _scalar_schema(topic: str) -> dict[str, Any]:
    return {
        "title": topic,
        "type": "object",
        "additionalProperties": {"type": "number"},
        "properties": {"step": {"type": "integer"}},
    }


def _clean(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if hasattr(x, "tolist"):
        return _clean(x.tolist())
    return x


class MCAPLogger:
    """Writes one ``.mcap`` file; call :meth:`close` (or use as a context manager)."""

    def __init__(self, path: str | Path, chunk_size: int = 64 * 1024, flush_every_s: float = 1.0) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("wb")
        self._writer = Writer(self._file, chunk_size=chunk_size)
        self._writer.start(profile="", library="barrierflow")
        self._channels: dict[str, int] = {}
        self._closed = False
        self.flush_every_s = flush_every_s
        self._flushed_at = time.monotonic()
        self.flush()

    def _channel(self, topic: str) -> int:
        if topic not in self._channels:
            schema = _SCHEMAS.get(topic) or _scalar_schema(topic)
            sid = self._writer.register_schema(
                name=topic.strip("/").replace("/", ".") or "root",
                encoding="jsonschema",
                data=json.dumps(schema).encode(),
            )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        return self._channels[topic]

    def log(self, topic: str, message: dict[str, Any], log_time_ns: int | None = None) -> None:
        """Write one JSON message on ``topic``."""
        t = time.time_ns() if log_time_ns is None else int(log_time_ns)
        data = json.dumps(_clean(message)).encode()
        self._writer.add_message(self._channel(topic), log_time=t, data=data, publish_time=t)
        if topic == "/events" or time.monotonic() - self._flushed_at >= self.flush_every_s:
            self.flush()

    def log_scalars(self, group: str, step: int, values: dict[str, float]) -> None:
        """Scalars of ``group`` (``train``/``val``/...) on topic ``/<group>``."""
        self.log(f"/{group}", {"step": int(step), **{k: float(v) for k, v in values.items()}})

    def log_config(self, config: dict[str, Any]) -> None:
        """The resolved configuration, once."""
        self.log("/config", {"config": config})

    def log_event(self, event: str, data: dict[str, Any] | None = None) -> None:
        """A named event (fit start/end, checkpoint written, ...)."""
        self.log("/events", {"event": event, "data": data or {}})

    def log_trace(self, step: int, trace: Any) -> None:
        """A :class:`barrierflow.flow.SampleTrace`-like object or ``list[dict]``: one
        message per denoising step (``tau`` plus every logged value)."""
        rows = trace.to_records() if hasattr(trace, "to_records") else trace
        if hasattr(rows, "steps"):
            rows = rows.steps
        for i, row in enumerate(rows):
            row = dict(row) if isinstance(row, dict) else dict(vars(row))
            tau = row.pop("tau", None)
            k = row.pop("step", i)
            self.log(
                "/sampler/trace",
                {"step": int(step), "denoise_step": int(k), "tau": tau, "values": row},
            )

    def log_rollout(
        self, episode: int, joints: Any, names: list[str], fps: float, start_ns: int = 0
    ) -> None:
        """A joint trajectory ``(T, n)``: one message per time step at ``1/fps`` spacing."""
        rows = joints.tolist() if hasattr(joints, "tolist") else joints
        for i, q in enumerate(rows):
            t_ns = start_ns + round(i * 1e9 / fps)
            self.log(
                "/rollout/joints",
                {"episode": int(episode), "t": i / fps, "joints": dict(zip(names, q, strict=True))},
                t_ns,
            )

    def flush(self) -> None:
        """Close the chunk in progress and hand every byte to the OS (survives ``kill -9``)."""
        self._writer.flush()
        self._flushed_at = time.monotonic()

    def close(self) -> None:
        """Finish the file (writes the summary so readers can seek)."""
        if not self._closed:
            self._writer.finish()
            self._file.close()
            self._closed = True

    def __enter__(self) -> MCAPLogger:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def read_messages(path: str | Path) -> list[tuple[str, int, dict[str, Any]]]:
    """``(topic, log_time_ns, message)`` of every message in ``path``, in file order.

    A log cut short (a killed process) yields the messages before the cut; an empty or
    non-MCAP file raises a ValueError naming it. :func:`read_log` also says whether it was cut.
    """
    return read_log(path)[0]


def read_log(path: str | Path) -> tuple[list[tuple[str, int, dict[str, Any]]], bool]:
    """``(messages, complete)``: :func:`read_messages` plus whether the file ended properly."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader
    from zstandard import ZstdError

    path = Path(path)
    out: list[tuple[str, int, dict[str, Any]]] = []
    complete = True
    with path.open("rb") as f:
        if f.read(8)[:5] != b"\x89MCAP":
            size = path.stat().st_size
            raise ValueError(f"{str(path)!r}: not an MCAP log ({'empty' if size == 0 else f'{size} bytes, bad magic'})")
        f.seek(0)
        try:
            for _schema, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                out.append((channel.topic, message.log_time, json.loads(message.data)))
        except (McapError, EOFError, ValueError, KeyError, struct.error, ZstdError, OverflowError, MemoryError):
            complete = False  # cut or damaged inside a record (chunk, length field): keep what came before
    if complete:
        complete = _has_footer(path)
    return out, complete


def _has_footer(path: Path) -> bool:
    """Whether ``path`` ends with MCAP's closing magic (written by :meth:`MCAPLogger.close`)."""
    with path.open("rb") as f:
        f.seek(0, 2)
        if f.tell() < 16:
            return False
        f.seek(-8, 2)
        return f.read(8)[:5] == b"\x89MCAP"
