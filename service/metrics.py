"""Prometheus metrics of the service, one registry per app (so apps and tests never share state).

Durations are histograms in seconds, aggregable across replicas, with buckets that resolve 1 ms
to 5 s. FPS is both a counter (``dima_frames_total``, for ``rate()``) and a ready-made gauge
over a sliding window; the gauge and the stream-state count are computed at scrape time.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, ProcessCollector
from prometheus_client.core import GaugeMetricFamily

LATENCY_BUCKETS = (0.001, 0.002, 0.003, 0.005, 0.0075, 0.01, 0.015, 0.02, 0.03, 0.05, 0.075, 0.1,
                   0.15, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0)  # fmt: skip
BATCH_BUCKETS = (1, 2, 3, 4, 6, 8, 12, 16, 32, 64)
FPS_WINDOW_S = 10.0


class FrameRate:
    """Frames planned per second over the last FPS_WINDOW_S, per (model, mode)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic):
        self.clock = clock
        self._events: dict[tuple[str, str], deque[tuple[float, int]]] = {}
        self._lock = threading.Lock()

    def add(self, model: str, mode: str, frames: int) -> None:
        now = self.clock()
        with self._lock:
            events = self._events.setdefault((model, mode), deque())
            events.append((now, frames))
            _drop_older(events, now)  # bounded even when nobody scrapes

    def rates(self) -> dict[tuple[str, str], float]:
        now = self.clock()
        with self._lock:
            out = {}
            for key, events in self._events.items():
                _drop_older(events, now)
                out[key] = sum(n for _, n in events) / FPS_WINDOW_S
            return out


def _drop_older(events: deque[tuple[float, int]], now: float) -> None:
    while events and events[0][0] < now - FPS_WINDOW_S:
        events.popleft()


class _ScrapeTime:
    """A collector evaluated at each scrape: FPS gauge, live stream states, queue depths."""

    def __init__(self, fps: FrameRate, stream_counts: Callable[[], dict[str, int]], models: list[str],
                 queue_depths: Callable[[], dict[str, int]]):  # fmt: skip
        self.fps, self.stream_counts, self.models = fps, stream_counts, models
        self.queue_depths = queue_depths

    def collect(self):
        g = GaugeMetricFamily("dima_frames_per_second", "Frames planned per second over the last "
                              f"{FPS_WINDOW_S:.0f} s", labels=["model", "mode"])  # fmt: skip
        for (model, mode), rate in sorted(self.fps.rates().items()):
            g.add_metric([model, mode], rate)
        yield g
        s = GaugeMetricFamily("dima_stream_states", "Streams whose previous BEV is kept", labels=["model"])
        counts = self.stream_counts()
        for model in self.models:
            s.add_metric([model], counts.get(model, 0))
        yield s
        q = GaugeMetricFamily("dima_queue_depth", "Frames admitted and not yet answered", labels=["model"])
        for model, depth in sorted(self.queue_depths().items()):
            q.add_metric([model], depth)
        yield q


SETTINGS_INFO = ("ort_threads", "max_batch", "max_batch_delay_ms", "queue_size", "deadline_ms", "warmup_runs")


class ServiceMetrics:
    def __init__(
        self,
        stream_counts: Callable[[], dict[str, int]],
        models: list[str],
        queue_depths: Callable[[], dict[str, int]] = dict,
    ):
        r = self.registry = CollectorRegistry()
        self.request = Histogram(
            "dima_request_duration_seconds",
            "Request duration in the server",
            ["endpoint", "model", "mode", "code"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.decode = Histogram(
            "dima_decode_duration_seconds",
            "Decoding and resizing a request's frames",
            ["model"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.queue = Histogram(
            "dima_queue_duration_seconds",
            "Time a request waited for its batch",
            ["model", "mode"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.inference = Histogram(
            "dima_inference_duration_seconds",
            "ONNX Runtime time of the batch",
            ["model", "mode"],
            buckets=LATENCY_BUCKETS,
            registry=r,
        )
        self.batch = Histogram(
            "dima_batch_size",
            "Requests per inference batch",
            ["model", "mode"],
            buckets=BATCH_BUCKETS,
            registry=r,
        )
        self.in_flight = Gauge("dima_requests_in_flight", "Requests being served", ["endpoint"], registry=r)
        self.frames = Counter("dima_frames_total", "Frames planned", ["model", "mode"], registry=r)
        self.failures = Counter(
            "dima_request_failures_total", "Failed requests by reason", ["endpoint", "reason"], registry=r
        )
        self.model_info = Gauge("dima_model_info", "Loaded models (value 1)", ["model", "version", "sha256"],
                                registry=r)  # fmt: skip
        self.ready = Gauge("dima_ready", "1 once every configured model is loaded and warmed", registry=r)
        self.queue_capacity = Gauge("dima_queue_capacity", "Frames a model admits before 503", ["model"],
                                    registry=r)  # fmt: skip
        # what an operator (and the load test's report) needs to read a latency curve: fixed at start
        self.settings_info = Gauge("dima_settings_info", "The serving settings in force (value 1)",
                                   list(SETTINGS_INFO), registry=r)  # fmt: skip
        self.fps = FrameRate()
        self.ask = None  # AskMetrics, once an MLLM is served
        r.register(_ScrapeTime(self.fps, stream_counts, models, queue_depths))
        # process_cpu_seconds_total, process_resident_memory_bytes...: the standard names dashboards
        # and the load test's CPU per request read; read from /proc, so Linux only (elsewhere: none)
        ProcessCollector(registry=r)

    def planned(self, model: str, mode: str, frames: int = 1) -> None:
        self.frames.labels(model, mode).inc(frames)
        self.fps.add(model, mode, frames)
