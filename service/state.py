"""What one running app holds: settings, loaded models, their batchers, stream states, metrics.

Created in the lifespan (``start``) and torn down after it; routers reach it through
``deps.StateDep``.
"""

from __future__ import annotations

import asyncio
import logging
import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from service.admission import Admission
from service.ask_metrics import AskMetrics
from service.batcher import MicroBatcher
from service.decode import DecodeRate
from service.metrics import SETTINGS_INFO, ServiceMetrics
from service.models import ModelLoadError, ServedModel, load_model
from service.settings import Settings
from service.stats import ModelStats
from service.streams import StreamStates

if TYPE_CHECKING:
    from service.asking import AskEngine

log = logging.getLogger("dima.service")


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
    dual_batchers: dict[str, MicroBatcher] = field(default_factory=dict)  # models with dual.onnx
    admission: dict[str, Admission] = field(default_factory=dict)
    decode_rate: DecodeRate = field(default_factory=DecodeRate)
    streams: StreamStates | None = None
    metrics: ServiceMetrics | None = None
    inference: ThreadPoolExecutor | None = None
    decoding: ThreadPoolExecutor | None = None
    parsing: ThreadPoolExecutor | None = None  # V2 tensor bodies
    ready: bool = False
    draining: bool = False  # SIGTERM came: not ready, no new work (service.server)
    active: int = 0  # work requests (POST) in flight, counted by the intake middleware
    load_errors: dict[str, str] = field(default_factory=dict)  # model -> why it did not load
    started: int = field(default_factory=lambda: int(time.time()))  # Unix seconds: /v1/models' "created"
    ask: AskEngine | None = None  # the MLLM behind /ask, with --ask true
    ask_error: str | None = None  # why it is not served, when asked for
    stats: dict[str, ModelStats] = field(
        default_factory=lambda: defaultdict(ModelStats)
    )  # Triton's statistics

    async def start(self) -> None:
        s = self.settings
        self.streams = StreamStates(s.max_streams, s.stream_ttl_s)
        self.metrics = ServiceMetrics(self.streams.counts, s.models, self._queue_depths)
        self.metrics.settings_info.labels(*(f"{getattr(s, k):g}" for k in SETTINGS_INFO)).set(1)
        loop = asyncio.get_running_loop()
        for name in s.models:
            try:
                model = await loop.run_in_executor(None, load_model, s.model_dir, name, s.ort_threads, s.int8,
                                                   s.ort_spin)  # fmt: skip
                self.models[name] = model
            except ModelLoadError as err:  # keep serving probes and metrics; never turn ready
                self.load_errors[name] = str(err)
                log.error("model %s did not load, /readyz stays false: %s", name, err)
        # one inference thread per session: each runs its batches back to back with ort_threads cores
        self.inference = ThreadPoolExecutor(max(1, len(self.models)), thread_name_prefix="inference")
        self.decoding = ThreadPoolExecutor(s.decode_threads, thread_name_prefix="decode")
        self.parsing = ThreadPoolExecutor(1, thread_name_prefix="parse")
        sizes = {m.image_size for m in self.models.values()}
        if sizes:  # the largest input the decode rate is measured at: the most pixels kept per frame
            size = max(sizes, key=lambda hw: hw[0] * hw[1])
            await loop.run_in_executor(self.decoding, self.decode_rate.calibrate, size)
        for name, model in self.models.items():
            self.metrics.model_info.labels(name, model.version, model.sha256).set(1)
            self.metrics.queue_capacity.labels(name).set(s.queue_size)
            frame_s = await self._warm(loop, model)
            frame_s = 0.05 if frame_s is None else frame_s
            dual_s = None if model.dual is None else await self._warm(loop, model, dual=True)
            self.admission[name] = Admission(s.queue_size, frame_s, decode_threads=s.decode_threads,
                                             bulk_slice=max(1, s.max_batch // 2), dual_s=dual_s)  # fmt: skip
            admission = self.admission[name]
            batcher = MicroBatcher(model.run_feed, self.inference, s.max_batch, s.max_batch_delay_ms / 1e3,
                                   on_batch=self._batch_observer(name),
                                   planning=lambda a=admission: a.in_system > 0,
                                   on_bulk=admission.observe_bulk)  # fmt: skip
            batcher.start()
            self.batchers[name] = batcher
            if model.dual is not None:  # its own queue: a dual batch runs the other graph
                dual = MicroBatcher(model.run_dual, self.inference, s.max_batch, s.max_batch_delay_ms / 1e3,
                                    on_batch=self._batch_observer(name, "dual"))  # fmt: skip
                dual.start()
                self.dual_batchers[name] = dual
        if s.ask:
            await self._start_ask(loop)
        self.ready = not self.load_errors
        self.metrics.ready.set(float(self.ready))

    async def _start_ask(self, loop) -> None:
        """Load and warm the MLLM (its own pool, one ONNX Runtime thread a graph); a failure keeps
        /readyz false and /ask answering why."""
        from service.asking import AskEngine  # here: asking imports this module
        from service.mllm.runtime import MLLMLoadError, MLLMRuntime

        s = self.settings
        try:
            rt = await loop.run_in_executor(None, MLLMRuntime, s.model_dir / s.ask_model, 1)
            await loop.run_in_executor(None, rt.warmup)
        except Exception as err:  # a missing or tampered file, or onnxruntime's own (a corrupt graph)
            why = str(err) if isinstance(err, MLLMLoadError) else f"{type(err).__name__}: {err}"
            self.load_errors[s.ask_model] = self.ask_error = f"MLLM {s.ask_model} did not load: {why}"
            log.error("%s; /readyz stays false", self.ask_error)
            return
        self.ask = AskEngine(rt, s.ask_threads, s.ask_queue, s.frame_cache, s.ask_max_wait_ms / 1e3)
        slots = self.ask.slots
        self.metrics.ask = AskMetrics(self.metrics.registry, rt.name, lambda: (slots.running, slots.waiting))

    async def _warm(self, loop, model, dual: bool = False) -> float | None:
        """Warm one graph (planner.onnx, or dual.onnx with ``dual``): seconds per frame of its timed
        runs, the admission's cost to start from (None with no warm-up runs)."""
        runs = self.settings.warmup_runs
        if not runs:
            return None
        t = time.perf_counter()
        await loop.run_in_executor(self.inference, model.warmup, runs, 1, dual)
        seconds = (time.perf_counter() - t) / runs
        # once at the largest batch: ONNX Runtime's arena keeps its peak from the start, instead of
        # growing in steps the first time load makes a large batch (soak: +11%)
        await loop.run_in_executor(self.inference, model.warmup, 1, self.settings.max_batch, dual)
        return seconds

    def begin_drain(self) -> None:
        self.draining, self.ready = True, False
        if self.metrics is not None:
            self.metrics.ready.set(0.0)

    def _queue_depths(self) -> dict[str, int]:
        return {name: a.frames for name, a in self.admission.items()}

    def _batch_observer(self, name: str, mode: str = "vision"):
        def observe(size: int, seconds: float) -> None:  # in the event loop, after each batch
            self.metrics.batch.labels(name, mode).observe(size)
            self.admission[name].observe_batch(size, seconds, dual=mode == "dual")

        return observe

    async def stop(self) -> None:
        self.ready = False
        if self.metrics is not None:
            self.metrics.ready.set(0.0)
        for batcher in (*self.batchers.values(), *self.dual_batchers.values()):
            await batcher.stop()
        for pool in (self.inference, self.decoding, self.parsing):
            if pool is not None:
                pool.shutdown(wait=False, cancel_futures=True)
        if self.ask is not None:
            self.ask.close()
