"""Stamp-based synchroniser for colour, depth, camera_info and detections (no message_filters wheel).

Messages are keyed by stream and by header stamp in nanoseconds. A set is emitted once every
stream holds a message within ``slop`` of the newest stamp seen on the stream that completed it;
older messages are dropped, so stale inputs are never paired with new ones.

Time faults, reported through ``on_event(kind, message)`` (kinds: ``duplicate``, ``out_of_order``,
``time_backwards``, ``time_jump``, ``unpaired``):
- a message no newer than the last emitted set (a duplicate frame, or one arriving late) is dropped;
- a stamp more than ``reset_back_ns`` before the last emitted set (a bag looping, a clock reset)
  resets the synchroniser and is accepted as the start of a new timeline;
- a set more than ``jump_ns`` after the previous one (a pause, a bag skipping ahead) is emitted
  after the event, so a node can drop state predicted across the gap;
- a message evicted from a full queue without ever being paired is counted as ``unpaired``, and
  ``waiting_for()`` names the streams the others are waiting on (a topic that stopped, or whose
  stamps never come within ``slop`` of the others').
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

from minebl_ros.core.errors import MineblError


class SyncError(MineblError, ValueError):
    """A message for a stream the synchroniser does not know, or a bad configuration."""


class StampSynchronizer:
    """Approximate-time pairing of several streams; calls ``callback(*msgs)`` in stream order."""

    def __init__(
        self,
        streams: Sequence[str],
        callback: Callable[..., Any],
        slop_ns: int = 5_000_000,
        queue_size: int = 10,
        reset_back_ns: int = 1_000_000_000,
        jump_ns: int = 2_000_000_000,
        on_event: Callable[[str, str], Any] | None = None,
    ) -> None:
        if len(set(streams)) != len(streams) or not streams:
            raise SyncError(f"streams must be distinct and non-empty, got {list(streams)}")
        if reset_back_ns <= slop_ns or jump_ns <= 0:
            raise SyncError(
                f"reset_back_ns {reset_back_ns} must exceed slop_ns {slop_ns}, jump_ns {jump_ns} must be positive"
            )
        self._streams = list(streams)
        self._queues: dict[str, deque[tuple[int, Any]]] = {s: deque(maxlen=queue_size) for s in streams}
        self._callback = callback
        self._slop = int(slop_ns)
        self._reset_back = int(reset_back_ns)
        self._jump = int(jump_ns)
        self._on_event = on_event
        self._last_emitted: int | None = None
        self.dropped_backwards = 0
        self.dropped_unpaired = 0
        self.resets = 0

    @property
    def last_emitted(self) -> int | None:
        return self._last_emitted

    def reset(self) -> None:
        """Forget queued messages and the last stamp (after a bag loops or time jumps back)."""
        for q in self._queues.values():
            q.clear()
        self._last_emitted = None

    def _event(self, kind: str, message: str) -> None:
        if self._on_event is not None:
            self._on_event(kind, message)

    def waiting_for(self) -> list[str]:
        """Streams with nothing queued while another stream's queue is at least half full."""
        full = max(len(q) for q in self._queues.values())
        if full < max(1, (self._queues[self._streams[0]].maxlen or 2) // 2):
            return []
        return [s for s in self._streams if not self._queues[s]]

    def add(self, stream: str, stamp_ns: int, msg: Any) -> bool:
        """Queue a message; returns True when it completed a set and the callback ran."""
        if stream not in self._queues:
            raise SyncError(f"unknown stream '{stream}' (known: {', '.join(self._streams)})")
        last = self._last_emitted
        if last is not None and stamp_ns < last - self._reset_back:
            self.resets += 1
            self.reset()
            self._event(
                "time_backwards",
                f"{stream} stamp went back {(last - stamp_ns) * 1e-9:.3f} s (bag loop or clock reset): "
                "synchroniser and tracking state reset",
            )
        elif last is not None and stamp_ns <= last + (self._slop if stamp_ns >= last else 0):
            self.dropped_backwards += 1
            kind = "duplicate" if stamp_ns == last else "out_of_order"
            self._event(kind, f"{stream} stamp {stamp_ns} is not newer than the last paired frame {last}: dropped")
            return False
        q = self._queues[stream]
        if len(q) == q.maxlen:
            self.dropped_unpaired += 1
            waiting = self.waiting_for()
            why = f"waiting for {', '.join(waiting)}" if waiting else f"no stamps within {self._slop * 1e-6:.1f} ms"
            self._event("unpaired", f"{stream} message {q[0][0]} dropped unpaired ({why})")
        q.append((stamp_ns, msg))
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
        if self._last_emitted is not None and newest - self._last_emitted > self._jump:
            self._event(
                "time_jump",
                f"stamps jumped forward {(newest - self._last_emitted) * 1e-9:.3f} s: tracking state reset",
            )
        self._last_emitted = newest
        self._callback(*(c[2] for c in chosen))
        return True
