"""Admission control: how many frames a model takes in, decided before any work is done on them.

Every inference path (/plan, V2 infer, later /ask) asks for its frames (a /plan one, a V2 request
its batch) before decoding or parsing tensors. A model holds at most ``capacity`` frames of each
lane in the system (decoding, queued or running): /plan frames, and bulk frames (V2 batches, which
the batcher serves only when no /plan frame waits). It takes a request only when the work ahead
of it, at the model's measured cost per frame, leaves it time to finish within its deadline: for
a /plan frame the /plan frames already in and one bulk slice; for bulk rows everything, at the
slower of the frames' cost and the rate bulk rows were last seen to drain (behind /plan's frames
they go one a batch, so a batch-64 request can take many times its own inference). Otherwise
it is refused at once (503 with Retry-After) instead of queueing into a slow 504: under overload
the refusals cost microseconds and the admitted requests still meet their deadlines. A dual-mode
/plan frame (``dual``) counts as a /plan frame at its own measured cost: its graph runs both
branches, on the same inference thread.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager

HEADROOM = 0.8  # admit only what the estimate finishes within 80% of the time left: costs vary
EWMA = 0.1  # weight of the newest measurement in the running cost
BULK_MEMORY_S = 5.0  # a bulk drain rate older than this is forgotten: the next request measures it


class Overloaded(Exception):
    def __init__(self, reason: str, message: str, retry_after_s: int):
        super().__init__(message)
        self.reason, self.message, self.retry_after_s = reason, message, retry_after_s


class Admission:
    def __init__(self, capacity: int, frame_s: float, decode_s: float = 0.0, decode_threads: int = 1,
                 bulk_slice: int = 4, dual_s: float | None = None):  # fmt: skip
        """``frame_s``: inference seconds per frame to start from (the warm-up's); ``decode_s``:
        decode seconds per /plan frame (six images), shared by ``decode_threads`` threads;
        ``bulk_slice``: the most bulk rows in one batch (what a /plan frame may wait behind);
        ``dual_s``: inference seconds per dual-mode frame (None: the model has no dual graph)."""
        self.capacity, self.frame_s, self.decode_s = capacity, frame_s, decode_s
        self.decode_threads, self.bulk_slice = decode_threads, bulk_slice
        self.dual_s = frame_s if dual_s is None else dual_s
        self.in_system = 0  # /plan frames, dual ones included
        self.dual = 0  # of which dual-mode
        self.bulk = 0  # V2 rows; admission and costs are all kept on the event loop: no lock
        self.bulk_row_s = 0.0  # wall seconds per bulk row, as the batcher drains them
        self.bulk_seen = -math.inf  # time.monotonic() of that measurement (never: forgotten)

    @property
    def cost_s(self) -> float:
        """Seconds a frame adds to the backlog (inference, plus its share of the decode pool)."""
        return self.frame_s + self.decode_s / self.decode_threads

    @property
    def frames(self) -> int:
        """Frames admitted and not yet answered, both lanes."""
        return self.in_system + self.bulk

    def backlog_s(self, frames: int = 0, bulk: bool = False, dual: bool = False) -> float:
        """Estimated seconds until ``frames`` more frames of a lane would be done."""
        duals = (self.dual + frames * dual) * (self.dual_s - self.frame_s)  # what dual's graph adds
        if bulk:
            drain = self.bulk_drain_s()
            ahead = (self.frames + frames) * self.cost_s
            return max(ahead, (self.bulk + frames) * drain if drain else 0.0) + duals
        slice_s = min(self.bulk, self.bulk_slice) * self.frame_s  # one bulk batch may be running
        return (self.in_system + frames) * self.cost_s + duals + slice_s

    def admit(self, frames: int, remaining_s: float, bulk: bool = False, dual: bool = False) -> None:
        """Take ``frames`` in (``dual``: /plan frames in dual mode), or raise Overloaded. Call
        ``release`` with the same lane when they are done."""
        held = self.bulk if bulk else self.in_system
        busy = self.frames if bulk else held  # bulk rows wait for /plan's frames too
        if held + frames > self.capacity:
            lane = "bulk (V2) " if bulk else ""
            raise Overloaded("queue_full", f"{held} {lane}frames in the system (capacity "
                             f"{self.capacity}); retry shortly", self._retry_after())  # fmt: skip
        if busy and self.backlog_s(frames, bulk, dual) > HEADROOM * remaining_s:
            est, left = self.backlog_s(frames, bulk, dual) * 1e3, remaining_s * 1e3
            msg = f"the backlog would take ~{est:.0f} ms, past the {left:.0f} ms left; retry shortly"
            raise Overloaded("overloaded", msg, self._retry_after())
        if bulk:
            self.bulk += frames
        else:
            self.in_system += frames
            self.dual += frames * dual

    def release(self, frames: int, bulk: bool = False, dual: bool = False) -> None:
        if bulk:
            self.bulk -= frames
        else:
            self.in_system -= frames
            self.dual -= frames * dual

    @contextmanager
    def slot(self, frames: int, remaining_s: float, bulk: bool = False, dual: bool = False):
        self.admit(frames, remaining_s, bulk, dual)
        try:
            yield
        finally:
            self.release(frames, bulk, dual)

    def observe_batch(self, frames: int, seconds: float, dual: bool = False) -> None:
        if dual:
            self.dual_s += EWMA * (seconds / frames - self.dual_s)
        else:
            self.frame_s += EWMA * (seconds / frames - self.frame_s)

    def observe_bulk(self, rows: int, wall_s: float) -> None:
        """``rows`` bulk rows ran after the bulk lane had waited ``wall_s`` for them (batcher)."""
        drain, per_row = self.bulk_drain_s(), wall_s / rows
        self.bulk_row_s = per_row if drain is None else drain + EWMA * (per_row - drain)
        self.bulk_seen = time.monotonic()

    def bulk_drain_s(self) -> float | None:
        """Wall seconds per bulk row lately, or None when not measured within ``BULK_MEMORY_S``."""
        return self.bulk_row_s if time.monotonic() - self.bulk_seen <= BULK_MEMORY_S else None

    def observe_decode(self, seconds: float) -> None:
        self.decode_s += EWMA * (seconds - self.decode_s)

    def _retry_after(self) -> int:
        return max(1, math.ceil(self.backlog_s(bulk=True)))
