"""Micro-batching: concurrent jobs share a call, results stay theirs, large jobs are sliced and
share batches fairly, deadlines are enforced."""

import asyncio
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from service.batcher import DeadlineExceeded, MicroBatcher


def _run(coro):
    return asyncio.run(coro)


def feed(values) -> dict[str, np.ndarray]:
    v = np.asarray(values, np.float32)
    return {"x": v, "y": np.stack([v, -v], 1)}  # two inputs, rows on axis 0


def times_ten(calls: list):
    def run(f):
        calls.append(f["x"].tolist())
        return {"out": f["x"] * 10, "pair": f["y"]}

    return run


def test_concurrent_jobs_share_batches_and_keep_their_rows():
    calls = []

    async def main():
        b = MicroBatcher(times_ten(calls), ThreadPoolExecutor(1), max_batch=4, max_delay_s=0.02)
        b.start()
        out = await asyncio.gather(*(b.submit(feed([i]), timeout_s=5) for i in range(10)))
        await b.stop()
        return out

    out = _run(main())
    assert [r["out"].tolist() for r, _ in out] == [[i * 10.0] for i in range(10)]
    assert [r["pair"].tolist() for r, _ in out] == [[[i, -i]] for i in range(10)]
    sizes = [len(c) for c in calls]
    assert max(sizes) == 4 and sum(sizes) == 10 and len(sizes) < 10
    assert all(info.batch_size in sizes and info.queue_s >= 0 for _, info in out)


def test_a_large_job_is_sliced_and_a_small_one_is_not_stuck_behind_it():
    calls, started = [], threading.Event()
    gate = threading.Event()

    def run(f):
        started.set()
        gate.wait(5)  # hold the first batch until the small job has arrived
        return times_ten(calls)(f)

    async def main():
        b = MicroBatcher(run, ThreadPoolExecutor(1), max_batch=4)
        b.start()
        big = asyncio.ensure_future(b.submit(feed(range(100, 120)), timeout_s=5))  # 20 rows
        while not started.is_set():
            await asyncio.sleep(0.001)
        small = asyncio.ensure_future(b.submit(feed([7]), timeout_s=5))
        await asyncio.sleep(0.01)
        gate.set()
        out = await asyncio.gather(big, small)
        await b.stop()
        return out

    (big, _), (small, _) = _run(main())
    assert big["out"].tolist() == [10.0 * v for v in range(100, 120)]  # all its rows, in order
    assert small["out"].tolist() == [70.0]
    assert all(len(c) <= 4 for c in calls)
    assert any(7.0 in c for c in calls[:2])  # the small job rode in the batch after the first, not the sixth


def test_a_job_past_its_deadline_is_not_run():
    gate = threading.Event()
    calls = []

    def run(f):
        gate.wait(5)
        return times_ten(calls)(f)

    async def main():
        b = MicroBatcher(run, ThreadPoolExecutor(1), max_batch=1)
        b.start()
        first = asyncio.ensure_future(b.submit(feed([1]), timeout_s=5))
        await asyncio.sleep(0.05)
        with pytest.raises(DeadlineExceeded):
            await b.submit(feed([2]), timeout_s=0.05)
        gate.set()
        got = (await first)[0]["out"].tolist()
        await asyncio.sleep(0.05)
        await b.stop()
        return got

    assert _run(main()) == [10.0]
    assert [2.0] not in calls


def test_a_failing_batch_fails_its_jobs_and_the_batcher_keeps_serving():
    def run(f):
        if (f["x"] < 0).any():
            raise RuntimeError("boom")
        return {"out": f["x"]}

    async def main():
        b = MicroBatcher(run, ThreadPoolExecutor(1), max_batch=1)
        b.start()
        with pytest.raises(RuntimeError, match="boom"):
            await b.submit(feed([-1, 2]), timeout_s=5)
        ok = await b.submit(feed([3]), timeout_s=5)
        await b.stop()
        return ok[0]["out"].tolist()

    assert _run(main()) == [3.0]


def test_plan_rows_go_before_bulk_rows_and_bulk_comes_in_small_slices():
    calls, started, gate = [], threading.Event(), threading.Event()

    def run(f):
        started.set()
        gate.wait(5)
        return times_ten(calls)(f)

    async def main():
        b = MicroBatcher(run, ThreadPoolExecutor(1), max_batch=8)
        b.start()
        bulk = asyncio.ensure_future(b.submit(feed(range(100, 124)), timeout_s=5, bulk=True))  # 24 rows
        while not started.is_set():
            await asyncio.sleep(0.001)
        plans = [asyncio.ensure_future(b.submit(feed([i]), timeout_s=5)) for i in range(3)]
        await asyncio.sleep(0.01)
        gate.set()
        await asyncio.gather(bulk, *plans)
        await b.stop()

    _run(main())
    assert calls[0] == [100.0, 101.0, 102.0, 103.0]  # a bulk slice is half a batch
    assert sorted(calls[1]) == [0.0, 1.0, 2.0]  # the plans, together, before any more bulk rows
    assert all(len(c) <= 4 for c in calls[2:]) and sum(len(c) for c in calls) == 27


@pytest.mark.parametrize("planning", [False, True])
def test_bulk_rows_go_one_a_batch_while_a_plan_frame_is_on_its_way(planning):
    calls = []

    async def main():
        b = MicroBatcher(times_ten(calls), ThreadPoolExecutor(1), max_batch=8, planning=lambda: planning)
        b.start()
        out, _ = await b.submit(feed(range(6)), timeout_s=5, bulk=True)
        await b.stop()
        return out["out"].tolist()

    assert _run(main()) == [0.0, 10.0, 20.0, 30.0, 40.0, 50.0]  # in order, whatever the slices
    assert [len(c) for c in calls] == ([1] * 6 if planning else [4, 2])


def test_the_bulk_lane_reports_how_fast_its_rows_drain():
    seen, calls = [], []

    def run(f):
        time.sleep(0.02)  # each batch takes 20 ms
        return times_ten(calls)(f)

    async def main():
        b = MicroBatcher(run, ThreadPoolExecutor(1), max_batch=8, planning=lambda: True,
                         on_bulk=lambda rows, wall: seen.append((rows, wall)))  # fmt: skip
        b.start()
        await b.submit(feed(range(3)), timeout_s=5, bulk=True)  # one row a batch: /plan is on its way
        await b.submit(feed([7]), timeout_s=5)  # a /plan frame alone: the bulk lane is not told
        await b.stop()

    _run(main())
    assert [rows for rows, _ in seen] == [1, 1, 1]
    assert all(0.02 <= wall < 1.0 for _, wall in seen)  # each waited at least its own batch
