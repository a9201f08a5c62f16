"""Micro-batching: concurrent requests for one model share one ONNX Runtime call.

A job is a feed of graph inputs with N rows (one row a frame): a /plan frame is one row, a KServe
V2 request as many as its batch. A batch takes up to ``max_batch`` rows, one row per waiting job
in turn (round robin), so a large job is served in slices across batches. Bulk jobs (V2 batches)
yield to the others: a batch holds bulk rows only when no /plan frame waits, and at most half of
``max_batch`` of them; while a /plan frame is on its way (``planning()``: admitted and decoding,
say) only one, so a /plan frame waits for at most one bulk row in flight. (With the server on a
core of its own, half of ``max_batch`` beside a flood of batch-64 V2 requests left /plan 47% of
its throughput alone, one row 65%: ``loadtest overload --pin``, docs/service.md.) The
first job of a batch waits at most ``max_delay_s`` for company; with 0, the default, a batch
takes what is queued: an idle service adds no wait, and under load the jobs that arrived while
the previous batch ran make the next.
The batch runs in the inference executor (never on the event loop) while the next one gathers.

Jobs come in through admission (``service.admission``), which bounds the frames in the system;
a job whose deadline passes while it waits is answered (``DeadlineExceeded`` -> 504) unrun.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import Executor
from dataclasses import dataclass, field

import numpy as np

Feed = dict[str, np.ndarray]  # graph input name -> [rows, ...]


class DeadlineExceeded(Exception):
    """The request's deadline passed before its result was ready."""


@dataclass(frozen=True)
class BatchInfo:
    """What a request learns about how it was served (for the timing breakdown and metrics):
    queue_s until its first row ran, inference_s over its batches, batch_size of its last."""

    queue_s: float
    inference_s: float
    batch_size: int


@dataclass(eq=False)  # compared by identity: jobs hold arrays
class _Job:
    feed: Feed
    rows: int
    deadline: float  # time.monotonic()
    enqueued: float
    future: asyncio.Future = field(repr=False)
    taken: int = 0  # rows handed to batches so far
    parts: list[Feed] = field(default_factory=list)  # outputs of the rows run so far, in order
    started: float | None = None
    inference_s: float = 0.0
    bulk: bool = False


def _expire(future: asyncio.Future) -> None:
    if not future.done():
        future.set_exception(DeadlineExceeded())


def rows_of(feed: Feed) -> int:
    return len(next(iter(feed.values())))


def concat(feeds: list[Feed]) -> Feed:
    return feeds[0] if len(feeds) == 1 else {k: np.concatenate([f[k] for f in feeds]) for k in feeds[0]}


class MicroBatcher:
    def __init__(
        self,
        run: Callable[[Feed], Feed],
        executor: Executor,
        max_batch: int = 8,
        max_delay_s: float = 0.0,
        on_batch: Callable[[int, float], None] | None = None,
        planning: Callable[[], bool] = lambda: False,
        on_bulk: Callable[[int, float], None] | None = None,
    ):
        """``run(feed) -> outputs`` (every output, rows in the feed's order) is called in
        ``executor``; ``on_batch(rows, seconds)`` is told about every batch run; ``planning()``
        says whether a /plan frame is on its way (then bulk rows go one a batch);
        ``on_bulk(rows, wall_s)`` about every batch with bulk rows: how many, and how long the
        bulk lane waited for them (since the previous bulk rows ran, or since it filled)."""
        self.run, self.executor, self.planning = run, executor, planning
        self.max_batch, self.max_delay_s = max_batch, max_delay_s
        self.on_batch, self.on_bulk = on_batch, on_bulk
        self._bulk_since: float | None = None  # bulk rows have waited since then (None: none wait)
        self._jobs: deque[_Job] = deque()  # waiting, in round-robin order
        self._arrived = asyncio.Event()
        self._task: asyncio.Task | None = None

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._loop())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)

    @property
    def depth(self) -> int:
        """Rows waiting for a batch."""
        return sum(j.rows - j.taken for j in self._jobs)

    async def submit(self, feed: Feed, timeout_s: float, bulk: bool = False) -> tuple[Feed, BatchInfo]:
        """Queue a feed; its outputs (rows in order) and how it was served. Raises DeadlineExceeded."""
        now = time.monotonic()
        loop = asyncio.get_running_loop()
        job = _Job(feed, rows_of(feed), now + timeout_s, now, loop.create_future(), bulk=bulk)
        if bulk and self._bulk_since is None:
            self._bulk_since = now
        self._jobs.append(job)
        self._arrived.set()
        # a timer on the job's own future, not wait_for(shield(...)): their two futures more
        # cost an answer two event-loop turns (about 0.1 ms here); the loop skips a done job
        timer = loop.call_at(loop.time() + timeout_s, _expire, job.future)
        try:
            return await job.future
        finally:
            timer.cancel()

    def _take(self) -> list[tuple[_Job, int, int]]:
        """Rows for the next batch, one per waiting job in turn, /plan frames before bulk rows:
        (job, first row, end row)."""
        now = time.monotonic()
        for j in list(self._jobs):
            if j.future.done() or j.deadline <= now:  # its client gave up, or it is too late
                self._jobs.remove(j)
                if not j.future.done():
                    j.future.set_exception(DeadlineExceeded())
        urgent = [j for j in self._jobs if not j.bulk]
        pool = urgent or list(self._jobs)
        budget = self.max_batch if urgent else 1 if self.planning() else max(1, self.max_batch // 2)
        counts: dict[_Job, int] = {}
        while budget and any(j.rows - j.taken - counts.get(j, 0) for j in pool):
            for j in pool:
                if budget and j.rows - j.taken - counts.get(j, 0) > 0:
                    counts[j] = counts.get(j, 0) + 1
                    budget -= 1
        pieces = []
        for j, k in counts.items():
            pieces.append((j, j.taken, j.taken + k))
            j.taken += k
            if j.started is None:
                j.started = now
            self._jobs.remove(j)
            if j.taken < j.rows:  # served jobs go to the back: round robin across batches
                self._jobs.append(j)
        return pieces

    def _bulk_ran(self, rows: int) -> None:
        """After a batch: tell ``on_bulk`` how fast the bulk lane drained, and restart its clock."""
        if self._bulk_since is None:  # no bulk rows wait: /plan-only traffic stops here
            return
        now = time.monotonic()
        if rows and self.on_bulk is not None:
            self.on_bulk(rows, now - self._bulk_since)
        waiting = any(j.bulk for j in self._jobs)  # served jobs have left the queue
        if rows or not waiting:  # a batch without bulk rows leaves the clock running
            self._bulk_since = now if waiting else None

    async def _gather(self) -> None:
        """Wait for a job; then, with ``max_delay_s``, for company up to a full batch."""
        while not self._jobs:
            self._arrived.clear()
            await self._arrived.wait()
        until = time.monotonic() + self.max_delay_s
        while self.depth < self.max_batch and (wait := until - time.monotonic()) > 0:
            self._arrived.clear()
            try:
                await asyncio.wait_for(self._arrived.wait(), wait)
            except TimeoutError:
                break

    async def _loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await self._gather()
            pieces = self._take()
            if not pieces:
                continue
            feed = concat([{k: v[a:b] for k, v in j.feed.items()} for j, a, b in pieces])
            start = time.monotonic()
            try:
                out = await loop.run_in_executor(self.executor, self.run, feed)
            except Exception as err:  # the batch failed: every job in it learns why
                for j, _, _ in pieces:
                    if j in self._jobs:
                        self._jobs.remove(j)
                    if not j.future.done():
                        j.future.set_exception(err)
                continue
            took = time.monotonic() - start
            rows = sum(b - a for _, a, b in pieces)
            if self.on_batch is not None:
                self.on_batch(rows, took)
            self._bulk_ran(sum(b - a for j, a, b in pieces if j.bulk))
            offset = 0
            for j, a, b in pieces:
                j.parts.append({k: v[offset : offset + b - a] for k, v in out.items()})
                j.inference_s += took
                offset += b - a
                if b == j.rows and not j.future.done():
                    info = BatchInfo(j.started - j.enqueued, j.inference_s, rows)
                    j.future.set_result((concat(j.parts), info))
