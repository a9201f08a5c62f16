"""Open-loop load: requests go out on a precomputed schedule, whether or not the server keeps up.

A closed-loop client waits for each answer before it sends the next, so a server that stalls
also stalls the client, and the requests that *would* have been sent meanwhile are never
measured (coordinated omission). Here request ``i`` is due at ``t0 + i / rate`` and its latency
is counted from that due time: time spent waiting for the event loop, for a free connection
(at most ``max_in_flight`` at once) or for the server all shows up. The send lag (actual send
minus due time) is kept too, so a late client is visible and not mistaken for a slow server.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import httpx

NOT_FINISHED = -1  # status of a request with no answer when the run's deadline came
NO_CONNECTION = 0  # the request failed below HTTP (refused, reset, timed out)

# make(i) -> (path with query, body, headers, keyframe index) of the i-th request
MakeRequest = Callable[[int], tuple[str, bytes, dict, int]]


def schedule(rate: float, duration_s: float, max_requests: int) -> list[float]:
    """Due times (s from the start) at a constant arrival rate, at most max_requests of them."""
    if rate <= 0 or duration_s <= 0:
        raise ValueError("rate and duration must be positive")
    n = min(max_requests, max(1, round(rate * duration_s)))
    return [i / rate for i in range(n)]


def latency_from_schedule(due: float, done: float) -> float:
    """What a user of a fixed-rate camera sees: from when the frame was due, not when it got sent."""
    return done - due


@dataclass
class OpenLoopRun:
    start: float  # monotonic time of the first due request
    end: float  # when the last answer came (or the deadline)
    # [due, latency_s, status, k, used_previous_frame, batch_size, server_total_ms, send_lag_s]
    rows: list[list] = field(default_factory=list)


async def open_loop(
    url: str,
    make: MakeRequest,
    rate: float,
    duration_s: float,
    *,
    max_requests: int = 100_000,
    max_in_flight: int = 64,
    timeout_s: float = 30.0,
    drain_s: float = 10.0,
    progress: Callable[[], None] | None = None,
) -> OpenLoopRun:
    """Send on schedule, wait at most ``drain_s`` after the last due time for the stragglers."""
    offsets = schedule(rate, duration_s, max_requests)
    rows: list[list | None] = [None] * len(offsets)
    gate = asyncio.Semaphore(max_in_flight)
    limits = httpx.Limits(max_connections=max_in_flight, max_keepalive_connections=max_in_flight)
    async with httpx.AsyncClient(base_url=url, timeout=timeout_s, limits=limits, trust_env=False) as client:

        async def one(i: int, due: float, path: str, body: bytes, headers: dict, k: int) -> None:
            async with gate:  # waiting here counts: the latency clock started at `due`
                sent = time.monotonic()
                used_prev = batch = server_ms = None
                try:
                    r = await client.post(path, content=body, headers=headers)
                    status = r.status_code
                    if status == 200:
                        out = r.json()
                        used_prev, batch = out["used_previous_frame"], out["batch_size"]
                        server_ms = out["timing"]["total_ms"]
                except httpx.TransportError:  # includes timeouts
                    status = NO_CONNECTION
            done = time.monotonic()
            rows[i] = [
                due,
                latency_from_schedule(due, done),
                status,
                k,
                used_prev,
                batch,
                server_ms,
                sent - due,
            ]
            if progress:
                progress()

        t0 = time.monotonic() + 0.05  # a little slack so the first request is not born late
        tasks = []
        for i, offset in enumerate(offsets):
            due = t0 + offset
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)
            # built at dispatch, not ahead: the body names the vehicle's stream and frame
            path, body, headers, k = make(i)
            tasks.append(asyncio.create_task(one(i, due, path, body, headers, k)))
        pending = set(tasks)
        if tasks:
            _, pending = await asyncio.wait(
                tasks, timeout=max(0.0, t0 + offsets[-1] + drain_s - time.monotonic())
            )
        for task in pending:
            task.cancel()
        await asyncio.gather(*pending, return_exceptions=True)
        end = time.monotonic()
    for i, row in enumerate(rows):
        if row is None:  # no answer by the deadline: counted, with the time it had waited so far
            rows[i] = [t0 + offsets[i], end - (t0 + offsets[i]), NOT_FINISHED, None, None, None, None, None]
    return OpenLoopRun(t0, end, rows)


def run_open_loop(url: str, make: MakeRequest, rate: float, duration_s: float, **kw) -> OpenLoopRun:
    return asyncio.run(open_loop(url, make, rate, duration_s, **kw))
