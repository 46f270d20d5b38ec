"""Stamp-based synchroniser for colour, depth, camera_info and detections (no message_filters wheel).

Messages are keyed by stream and by header stamp in nanoseconds. A set is emitted once every
stream holds a message within ``slop`` of the newest stamp seen on the stream that completed it;
older messages are dropped, so stale inputs are never paired with new ones.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from typing import Any


class SyncError(ValueError):
    """A message for a stream the synchroniser does not know."""


class StampSynchronizer:
    """Approximate-time pairing of several streams; calls ``callback(*msgs)`` in stream order."""

    def __init__(
        self,
        streams: Sequence[str],
        callback: Callable[..., Any],
        slop_ns: int = 5_000_000,
        queue_size: int = 10,
    ) -> None:
        if len(set(streams)) != len(streams) or not streams:
            raise SyncError(f"streams must be distinct and non-empty, got {list(streams)}")
        self._streams = list(streams)
        self._queues: dict[str, deque[tuple[int, Any]]] = {s: deque(maxlen=queue_size) for s in streams}
        self._callback = callback
        self._slop = int(slop_ns)
        self._last_emitted: int | None = None
        self.dropped_backwards = 0

    def reset(self) -> None:
        """Forget queued messages and the last stamp (after a bag loops or time jumps back)."""
        for q in self._queues.values():
            q.clear()
        self._last_emitted = None

    def add(self, stream: str, stamp_ns: int, msg: Any) -> bool:
        """Queue a message; returns True when it completed a set and the callback ran."""
        if stream not in self._queues:
            raise SyncError(f"unknown stream '{stream}' (known: {', '.join(self._streams)})")
        if self._last_emitted is not None and stamp_ns <= self._last_emitted - self._slop:
            self.dropped_backwards += 1
            return False
        self._queues[stream].append((stamp_ns, msg))
        return self._try_emit(stamp_ns)

    def _try_emit(self, pivot: int) -> bool:
        chosen = []
        for s in self._streams:
            best = None
            for stamp, m in self._queues[s]:
                d = abs(stamp - pivot)
                if d <= self._slop and (best is None or d < best[0]):
                    best = (d, stamp, m)
            if best is None:
                return False
            chosen.append(best)
        newest = max(c[1] for c in chosen)
        for s in self._streams:
            q = self._queues[s]
            while q and q[0][0] <= newest:
                q.popleft()
        self._last_emitted = newest
        self._callback(*(c[2] for c in chosen))
        return True
