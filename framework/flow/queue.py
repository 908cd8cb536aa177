"""The executed-action queue: a chunk's actions, popped one per control step, each optionally
passed through a post-hoc action filter (such as the E2E-CBF plugin) against the measured state."""

from __future__ import annotations

from collections import deque
from typing import Protocol

import torch


class ActionFilter(Protocol):
    """What a post-hoc safety filter provides: the safe action nearest ``q_desired`` (n,) from
    the robot's current state ``q_current`` (n,), in physical units."""

    def filter(self, q_desired: torch.Tensor, q_current: torch.Tensor) -> torch.Tensor: ...


class ActionQueue:
    """Push a chunk of physical actions (H, n) with :meth:`extend`; :meth:`pop` returns the next
    one, through ``action_filter`` when one is given (None: unchanged)."""

    def __init__(self, action_filter: ActionFilter | None = None) -> None:
        self.filter = action_filter
        self._queue: deque[torch.Tensor] = deque()

    def __len__(self) -> int:
        return len(self._queue)

    def extend(self, chunk: torch.Tensor) -> None:
        """Queue every waypoint of a chunk (H, n)."""
        if chunk.dim() != 2:
            raise ValueError(f"chunk: expected shape (H, n), got {tuple(chunk.shape)}")
        self._queue.extend(chunk.unbind(0))

    def pop(self, q_current: torch.Tensor) -> torch.Tensor:
        """The next queued action (n,), filtered for safety from ``q_current`` (n,) when a filter is set."""
        if not self._queue:
            raise IndexError(f"{type(self).__name__}.pop: the queue is empty; extend it with a chunk")
        action = self._queue.popleft()
        return action if self.filter is None else self.filter.filter(action, q_current)
