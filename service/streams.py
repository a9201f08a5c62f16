"""Per-stream temporal state: the previous frame's BEV of each camera rig that sends a stream_id.

Bounded both ways: at most ``max_streams`` entries (least recently used evicted first) and
none older than ``ttl_s`` (a vehicle that stopped sending is forgotten), so memory stays at
most ``max_streams`` x one BEV. A stream's state belongs to one model: switching model starts
the stream afresh rather than feeding one model another's features.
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

    def put(self, model: str, stream_id: str, bev: np.ndarray) -> None:
        key = (model, stream_id)
        with self._lock:
            self._states[key] = (self.clock(), np.array(bev, dtype=np.float32, copy=True))
            self._states.move_to_end(key)
            while len(self._states) > self.max_streams:
                self._states.popitem(last=False)

    def _expire(self) -> None:
        deadline = self.clock() - self.ttl_s
        # oldest-first is close to write order (a read moves an entry too); get() rechecks its own
        while self._states and next(iter(self._states.values()))[0] < deadline:
            self._states.popitem(last=False)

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
