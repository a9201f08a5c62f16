"""What one running app holds: settings, loaded models, their batchers, stream states, metrics.

Created in the lifespan (``start``) and torn down after it; routers reach it through
``deps.StateDep``.
"""

from __future__ import annotations

import asyncio
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

from service.batcher import MicroBatcher
from service.metrics import ServiceMetrics
from service.models import ServedModel, load_models
from service.settings import Settings
from service.streams import StreamStates


class ApiError(Exception):
    """A client-facing failure: HTTP status, a short machine-readable reason, a message."""

    def __init__(self, status: int, reason: str, message: str, headers: dict[str, str] | None = None):
        super().__init__(message)
        self.status, self.reason, self.message, self.headers = status, reason, message, headers


@dataclass
class AppState:
    settings: Settings
    models: dict[str, ServedModel] = field(default_factory=dict)
    batchers: dict[str, MicroBatcher] = field(default_factory=dict)
    streams: StreamStates | None = None
    metrics: ServiceMetrics | None = None
    inference: ThreadPoolExecutor | None = None
    decoding: ThreadPoolExecutor | None = None
    ready: bool = False

    async def start(self) -> None:
        s = self.settings
        self.streams = StreamStates(s.max_streams, s.stream_ttl_s)
        self.metrics = ServiceMetrics(self.streams.counts, s.models)
        loop = asyncio.get_running_loop()
        self.models = await loop.run_in_executor(None, load_models, s.model_dir, s.models, s.ort_threads)
        # one inference thread per session: each runs its batches back to back with ort_threads cores
        self.inference = ThreadPoolExecutor(len(self.models), thread_name_prefix="inference")
        self.decoding = ThreadPoolExecutor(2, thread_name_prefix="decode")
        for name, model in self.models.items():
            self.metrics.model_info.labels(name, model.version, model.sha256).set(1)
            batcher = MicroBatcher(model.run, self.inference, s.max_batch, s.max_batch_delay_ms / 1e3,
                                   s.queue_size, on_batch=self._batch_observer(name))  # fmt: skip
            batcher.start()
            self.batchers[name] = batcher
            await loop.run_in_executor(self.inference, model.warmup, s.warmup_runs)
        self.ready = True

    def _batch_observer(self, name: str):
        def observe(size: int, seconds: float) -> None:
            self.metrics.batch.labels(name, "vision").observe(size)

        return observe

    async def stop(self) -> None:
        self.ready = False
        for batcher in self.batchers.values():
            await batcher.stop()
        for pool in (self.inference, self.decoding):
            if pool is not None:
                pool.shutdown(wait=False, cancel_futures=True)
