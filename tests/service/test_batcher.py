"""Micro-batching: concurrent requests share a call, results stay theirs, limits are enforced."""

import asyncio
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from service.batcher import DeadlineExceeded, MicroBatcher, QueueFull


def _run(coro):
    return asyncio.run(coro)


def test_concurrent_requests_share_batches_and_keep_their_results():
    calls = []

    def run(items):
        calls.append(len(items))
        time.sleep(0.01)
        return [x["v"] * 10 for x in items]

    async def main():
        b = MicroBatcher(run, ThreadPoolExecutor(1), max_batch=4, max_delay_s=0.02, queue_size=64)
        b.start()
        # items holding arrays (as frames do) must not be compared by value
        out = await asyncio.gather(*(b.submit({"v": i, "a": np.zeros(3)}, timeout_s=5) for i in range(10)))
        await b.stop()
        return out

    out = _run(main())
    assert [r for r, _ in out] == [i * 10 for i in range(10)]
    assert max(calls) == 4 and sum(calls) == 10 and len(calls) < 10
    assert all(info.batch_size in calls and info.queue_s >= 0 for _, info in out)


def test_full_queue_refuses_at_once_and_deadline_is_enforced():
    release = threading.Event()

    def run(items):
        release.wait(5)
        return items

    async def main():
        b = MicroBatcher(run, ThreadPoolExecutor(1), max_batch=1, max_delay_s=0.0, queue_size=1)
        b.start()
        first = asyncio.ensure_future(b.submit("a", timeout_s=5))  # taken into the (blocked) batch
        await asyncio.sleep(0.05)
        second = asyncio.ensure_future(b.submit("b", timeout_s=0.1))  # waits in the queue
        await asyncio.sleep(0.01)
        t = time.monotonic()
        with pytest.raises(QueueFull):
            await b.submit("c", timeout_s=5)
        refused_in = time.monotonic() - t
        with pytest.raises(DeadlineExceeded):
            await second
        release.set()
        assert (await first)[0] == "a"
        await b.stop()
        return refused_in

    assert _run(main()) < 0.05


def test_a_failing_batch_fails_its_requests_and_the_batcher_keeps_serving():
    def run(items):
        if "bad" in items:
            raise RuntimeError("boom")
        return items

    async def main():
        b = MicroBatcher(run, ThreadPoolExecutor(1), max_batch=1, max_delay_s=0.0)
        b.start()
        with pytest.raises(RuntimeError, match="boom"):
            await b.submit("bad", timeout_s=5)
        ok = await b.submit("good", timeout_s=5)
        await b.stop()
        return ok[0]

    assert _run(main()) == "good"
