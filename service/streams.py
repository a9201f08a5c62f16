"""Per-stream temporal state: the previous frame's BEV of each camera rig that sends a stream_id.

Bounded both ways: at most ``max_streams`` entries (least recently used evicted first) and
none older than ``ttl_s`` (a vehicle that stopped sending is forgotten), so memory stays at
most ``max_streams`` x one BEV. A stream's state belongs to one model: switching model starts
the stream afresh rather than feeding one model another's features.

Frames may carry a ``timestamp`` (seconds, monotonic per stream). The planner is trained on 2 Hz
keyframes, so a frame is fused with the stream's previous state only when it follows it within
``max_gap_s``; a longer gap, or a repeated or older timestamp, plans afresh and says why. A late
(older) frame never overwrites the newer state it arrived after.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from collections.abc import Callable

import numpy as np


class StreamStates:
    def __init__(
        self, max_streams: int = 1024, ttl_s: float = 30.0, clock: Callable[[], float] = time.monotonic
    ):
        self.max_streams, self.ttl_s, self.clock = max_streams, ttl_s, clock
        self._states: OrderedDict[tuple[str, str], tuple[float, np.ndarray]] = OrderedDict()
        self._stamps: dict[tuple[str, str], float] = {}  # the sender's timestamp of each kept state
        self._lock = threading.Lock()  # the event loop reads, the inference thread writes

    def get(self, model: str, stream_id: str) -> np.ndarray | None:
        """The stream's last BEV for ``model``, or None (new, expired or evicted stream)."""
        key = (model, stream_id)
        with self._lock:
            self._expire()
            item = self._states.get(key)
            if item is None or item[0] < self.clock() - self.ttl_s:
                return None
            self._states.move_to_end(key)
            return item[1]

    def previous(
        self, model: str, stream_id: str, timestamp: float | None, max_gap_s: float
    ) -> tuple[np.ndarray | None, str]:
        """(the state to fuse or None, why): ``fused``, ``first_frame`` (none kept: new,
        expired or evicted), ``gap`` (more than ``max_gap_s`` since the previous frame) or
        ``not_after_previous`` (a repeated or older timestamp)."""
        bev = self.get(model, stream_id)
        if bev is None:
            return None, "first_frame"
        with self._lock:
            last = self._stamps.get((model, stream_id))
        if timestamp is None or last is None:  # nothing to compare: consecutive frames, as before
            return bev, "fused"
        if timestamp <= last:
            return None, "not_after_previous"
        if timestamp - last > max_gap_s:
            return None, "gap"
        return bev, "fused"

    def put(self, model: str, stream_id: str, bev: np.ndarray, timestamp: float | None = None) -> bool:
        """Keep ``bev`` as the stream's state; False (kept nothing) for a frame older than the state."""
        key = (model, stream_id)
        with self._lock:
            last = self._stamps.get(key)
            if timestamp is not None and last is not None and timestamp < last and key in self._states:
                return False
            self._states[key] = (self.clock(), np.array(bev, dtype=np.float32, copy=True))
            self._states.move_to_end(key)
            if timestamp is None:
                self._stamps.pop(key, None)
            else:
                self._stamps[key] = timestamp
            while len(self._states) > self.max_streams:
                self._drop(self._states.popitem(last=False)[0])
            return True

    def _drop(self, key: tuple[str, str]) -> None:
        self._stamps.pop(key, None)

    def _expire(self) -> None:
        deadline = self.clock() - self.ttl_s
        # oldest-first is close to write order (a read moves an entry too); get() rechecks its own
        while self._states and next(iter(self._states.values()))[0] < deadline:
            self._drop(self._states.popitem(last=False)[0])

    def counts(self) -> dict[str, int]:
        """Live streams per model (for the ``dima_stream_states`` gauge)."""
        with self._lock:
            self._expire()
            out: dict[str, int] = {}
            for model, _ in self._states:
                out[model] = out.get(model, 0) + 1
            return out

    def nbytes(self) -> int:
        with self._lock:
            return sum(bev.nbytes for _, bev in self._states.values())
