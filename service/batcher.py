"""Micro-batching: concurrent requests for one model share one ONNX Runtime call.

The first request of a batch waits at most ``max_delay_s`` for company, up to ``max_batch``.
With 0, the default, it takes only what is queued: an idle service adds no wait, and under load
the requests that arrived while the previous batch ran make the next batch. The batch runs in
the inference executor (never on the event loop) while the next one gathers.

The queue is bounded: a full queue refuses at once (``QueueFull`` -> 503 with Retry-After)
instead of letting latency grow without bound, and a request whose deadline passed while it
queued is answered (``DeadlineExceeded`` -> 504) without being run.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field
from typing import Any


class QueueFull(Exception):
    """The model's queue is full; retry after a moment."""


class DeadlineExceeded(Exception):
    """The request's deadline passed before its result was ready."""


@dataclass(eq=False)  # compared by identity: items may hold arrays
class _Job:
    item: Any
    deadline: float  # time.monotonic()
    enqueued: float
    future: asyncio.Future = field(repr=False)


@dataclass(frozen=True)
class BatchInfo:
    """What a request learns about how it was served (for the timing breakdown and metrics)."""

    queue_s: float
    inference_s: float
    batch_size: int


class MicroBatcher:
    def __init__(
        self,
        run: Callable[[Sequence[Any]], Sequence[Any]],
        executor: Executor,
        max_batch: int = 8,
        max_delay_s: float = 0.002,
        queue_size: int = 64,
        on_batch: Callable[[int, float], None] | None = None,
    ):
        """``run(items) -> results`` (same length and order) is called in ``executor``;
        ``on_batch(size, seconds)`` is told about every batch run (metrics)."""
        self.run, self.executor = run, executor
        self.max_batch, self.max_delay_s = max_batch, max_delay_s
        self.on_batch = on_batch
        self._queue: asyncio.Queue[_Job] = asyncio.Queue(maxsize=queue_size)
        self._task: asyncio.Task | None = None

    def start(self) -> None:
        self._task = asyncio.get_running_loop().create_task(self._loop())

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            await asyncio.gather(self._task, return_exceptions=True)

    @property
    def depth(self) -> int:
        return self._queue.qsize()

    async def submit(self, item: Any, timeout_s: float) -> tuple[Any, BatchInfo]:
        """Queue ``item``; its result and how it was served. Raises QueueFull, DeadlineExceeded."""
        now = time.monotonic()
        job = _Job(item, now + timeout_s, now, asyncio.get_running_loop().create_future())
        try:
            self._queue.put_nowait(job)
        except asyncio.QueueFull:
            raise QueueFull from None
        try:
            return await asyncio.wait_for(asyncio.shield(job.future), timeout_s)
        except TimeoutError:
            job.future.cancel()  # the batch loop skips it, and no result is left unretrieved
            raise DeadlineExceeded from None

    async def _loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            jobs = [await self._queue.get()]
            gather_until = time.monotonic() + self.max_delay_s
            while len(jobs) < self.max_batch:
                if not self._queue.empty():
                    jobs.append(self._queue.get_nowait())
                    continue
                wait = gather_until - time.monotonic()
                if wait <= 0:
                    break
                try:
                    jobs.append(await asyncio.wait_for(self._queue.get(), wait))
                except TimeoutError:
                    break
            start = time.monotonic()
            live = []
            for j in jobs:
                if j.future.done():  # its client gave up already
                    continue
                if j.deadline <= start:
                    j.future.set_exception(DeadlineExceeded())
                else:
                    live.append(j)
            if not live:
                continue
            try:
                results = await loop.run_in_executor(self.executor, self.run, [j.item for j in live])
            except Exception as err:  # the batch failed: every request in it learns why
                for j in live:
                    if not j.future.done():
                        j.future.set_exception(err)
                continue
            took = time.monotonic() - start
            if self.on_batch is not None:
                self.on_batch(len(live), took)
            for j, result in zip(live, results, strict=True):
                if not j.future.done():
                    j.future.set_result((result, BatchInfo(start - j.enqueued, took, len(live))))
