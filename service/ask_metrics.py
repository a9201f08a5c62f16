"""Metrics of /ask and /v1/chat/completions, named as LLM servers name them (vLLM's
``time_to_first_token_seconds``, ``time_per_output_token_seconds``, ``e2e_request_latency_seconds``,
prompt and generation token counters, requests running and waiting), under ``dima_ask_``, in the
service's registry. Histograms in seconds, labelled by model (the one MLLM loaded) only."""

from __future__ import annotations

from collections.abc import Callable

from prometheus_client import CollectorRegistry, Counter, Histogram
from prometheus_client.core import GaugeMetricFamily

TTFT_BUCKETS = (0.005, 0.01, 0.02, 0.03, 0.05, 0.075, 0.1, 0.15, 0.2, 0.3, 0.5, 0.75, 1.0, 2.0, 5.0, 10.0)
TPOT_BUCKETS = (0.001, 0.002, 0.003, 0.005, 0.0075, 0.01, 0.015, 0.02, 0.03, 0.05, 0.1, 0.25, 0.5)
E2E_BUCKETS = (0.01, 0.02, 0.05, 0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 20.0, 30.0)
FINISH = ("stop", "length", "cancelled")


class _Occupancy:
    """Requests running and waiting, read from the engine's slots at scrape time."""

    def __init__(self, model: str, counts: Callable[[], tuple[int, int]]):
        self.model, self.counts = model, counts

    def collect(self):
        running, waiting = self.counts()
        docs = {"running": "Questions in the MLLM's pool now", "waiting": "Questions admitted, waiting"}
        for name, value in (("running", running), ("waiting", waiting)):
            doc = docs[name]
            g = GaugeMetricFamily(f"dima_ask_requests_{name}", doc, labels=["model"])
            g.add_metric([self.model], value)
            yield g


class AskMetrics:
    def __init__(self, registry: CollectorRegistry, model: str, counts: Callable[[], tuple[int, int]]):
        self.model = model
        r = registry
        self.ttft = Histogram("dima_ask_time_to_first_token_seconds", "From arrival to the first "
                              "generated token", ["model"], buckets=TTFT_BUCKETS, registry=r)  # fmt: skip
        self.tpot = Histogram("dima_ask_time_per_output_token_seconds", "Seconds per generated token "
                              "after the first", ["model"], buckets=TPOT_BUCKETS, registry=r)  # fmt: skip
        self.e2e = Histogram("dima_ask_e2e_request_latency_seconds", "From arrival to the last token",
                             ["model"], buckets=E2E_BUCKETS, registry=r)  # fmt: skip
        self.prompt_tokens = Counter("dima_ask_prompt_tokens_total", "Prompt positions prefilled (scene "
                                     "and question)", ["model"], registry=r)  # fmt: skip
        self.generation_tokens = Counter("dima_ask_generation_tokens_total", "Tokens generated", ["model"],
                                         registry=r)  # fmt: skip
        self.finished = Counter("dima_ask_requests_finished_total", "Answers by finish reason (cancelled: "
                                "the client left)", ["model", "finish_reason"], registry=r)  # fmt: skip
        r.register(_Occupancy(model, counts))

    def answered(self, prompt: int, completion: int, ttft_s: float, total_s: float, gen_s: float,
                 finish: str) -> None:  # fmt: skip
        """One answer: ``ttft_s`` and ``total_s`` from arrival; ``gen_s`` the generation's own
        time after its first token, over which the per-token time is taken."""
        m = self.model
        self.ttft.labels(m).observe(ttft_s)
        self.e2e.labels(m).observe(total_s)
        if completion > 1:
            self.tpot.labels(m).observe(gen_s / (completion - 1))
        self.prompt_tokens.labels(m).inc(prompt)
        self.generation_tokens.labels(m).inc(completion)
        self.finished.labels(m, finish if finish in FINISH else "stop").inc()
