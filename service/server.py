"""uvicorn with a drain: on SIGTERM (or Ctrl-C) the service stops taking work but keeps answering.

At the first signal ``/readyz`` (and V2's ready) turn 503 at once, so a load balancer stops
sending; new inference requests get 503 ``draining`` with Retry-After before their bodies are
read; the requests already in flight finish. uvicorn is told to exit when none is left, or when
``drain_grace_s`` has passed, whatever a client does: a stalled upload is cut off then. A second
signal exits at once (uvicorn's own handling).
"""

from __future__ import annotations

import asyncio
import logging
import time

import uvicorn

from service.state import AppState

log = logging.getLogger("dima.service")
SHUTDOWN_S = 1.0  # of the grace, kept for uvicorn's own shutdown and the exit (measured about 0.7 s)


class DrainingServer(uvicorn.Server):
    def __init__(self, config: uvicorn.Config, state: AppState, grace_s: float):
        super().__init__(config)
        self.state, self.grace_s = state, grace_s
        self._loop: asyncio.AbstractEventLoop | None = None
        self._drain: asyncio.Task | None = None

    async def startup(self, sockets=None) -> None:
        self._loop = asyncio.get_running_loop()
        await super().startup(sockets)

    def handle_exit(self, sig, frame) -> None:
        if self.state.draining or self._loop is None:  # a second signal, or not serving yet
            return super().handle_exit(sig, frame)
        self.state.begin_drain()  # a flag and a gauge: safe in a signal handler
        self._loop.call_soon_threadsafe(self._start_drain)

    def _start_drain(self) -> None:
        self._drain = self._loop.create_task(self._wait_then_exit())

    async def _wait_then_exit(self) -> None:
        end = time.monotonic() + max(0.1, self.grace_s - SHUTDOWN_S)
        log.info("draining: %d request(s) in flight, at most %.1f s", self.state.active, self.grace_s)
        while self.state.active and time.monotonic() < end:
            await asyncio.sleep(0.01)
        # what is left (a stalled client) gets the rest of the grace, then uvicorn cancels it
        self.config.timeout_graceful_shutdown = max(0.1, end - time.monotonic())
        self.should_exit = True


def serve(app, state: AppState, host: str, port: int, grace_s: float) -> None:
    config = uvicorn.Config(app, host=host, port=port, workers=1, log_level="info", access_log=False)
    DrainingServer(config, state, grace_s).run()
