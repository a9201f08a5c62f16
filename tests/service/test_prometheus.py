"""The real service scraped by a real Prometheus that loads the shipped rule files: after a short
/plan load at tiny and base, PromQL over the service's histograms and the recording rules answers
finite per-model values, and every rule evaluates without error. Skipped without ``prometheus``."""

import bisect
import concurrent.futures
import json
import math
import shutil
import subprocess
import time
from pathlib import Path

import httpx
import pytest

from service.metrics import LATENCY_BUCKETS
from tests.service.conftest import free_port, multipart

pytestmark = pytest.mark.skipif(
    shutil.which("prometheus") is None, reason="prometheus not installed (apt-get install prometheus)"
)

RULES = Path(__file__).resolve().parents[2] / "deploy" / "prometheus"
RULE_FILES = [RULES / "recording.yml", RULES / "alerts.yml"]
TIMEOUT_S = 60
MODELS = ("tiny", "base")
META = {"tiny": {"command": "straight"}, "base": {"command": "left", "ego_status": [5.0, 0.0, 0.0]}}


class Prometheus:
    """``prometheus`` scraping one target every second, evaluating the rule files every second."""

    def __init__(self, tmp: Path, target: str):
        # JSON is YAML: no need to dump YAML
        config = {
            "global": {"scrape_interval": "1s", "evaluation_interval": "1s"},
            "rule_files": [str(f) for f in RULE_FILES],
            "scrape_configs": [{"job_name": "dima", "static_configs": [{"targets": [target]}]}],
        }
        (tmp / "prometheus.yml").write_text(json.dumps(config))
        port = free_port()
        self.url = f"http://127.0.0.1:{port}"
        self.log = tmp / "prometheus.log"
        cmd = ["prometheus", f"--config.file={tmp / 'prometheus.yml'}", f"--storage.tsdb.path={tmp / 'tsdb'}",
               f"--web.listen-address=127.0.0.1:{port}"]  # fmt: skip
        with open(self.log, "w") as log:
            self.proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT)

    def get(self, path: str, **params) -> dict:
        r = httpx.get(f"{self.url}/api/v1/{path}", params=params, timeout=5)
        assert r.status_code == 200, r.text
        body = r.json()
        assert body["status"] == "success", body
        return body["data"]

    def query(self, expr: str) -> dict[str, float]:
        """An instant query -> {model: value} (a series without a model label keys as '')."""
        data = self.get("query", query=expr)
        return {s["metric"].get("model", ""): float(s["value"][1]) for s in data["result"]}

    def per_model(self, expr: str) -> dict[str, float] | None:
        """The query's answer once it holds a finite value for each of MODELS, else None."""
        q = self.query(expr)
        return q if all(math.isfinite(q.get(m, math.nan)) for m in MODELS) else None

    def wait_for(self, what: str, check, deadline: float):
        """Poll ``check()`` until it returns something truthy; fail with its last value and the log."""
        last = None
        while time.monotonic() < deadline:
            assert self.proc.poll() is None, f"prometheus exited:\n{self.log_tail()}"
            try:
                last = check()
            except (httpx.TransportError, AssertionError) as err:  # not listening yet, or not ready
                last = err
            else:
                if last:
                    return last
            time.sleep(0.5)
        pytest.fail(f"timed out waiting for {what}; last answer: {last!r}\n{self.log_tail()}")

    def log_tail(self) -> str:
        return "\n".join(self.log.read_text().splitlines()[-20:])

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture
def prometheus(server, tmp_path):
    prom = Prometheus(tmp_path, server.url.removeprefix("http://"))
    try:
        yield prom
    finally:
        prom.stop()


def test_prometheus_scrapes_the_service_and_records_the_rules(server, prometheus, scene_jpegs):
    deadline = time.monotonic() + TIMEOUT_S
    up = prometheus.wait_for("the service target to be up",
                             lambda: prometheus.query('up{job="dima"} == 1'), deadline)  # fmt: skip
    assert list(up.values()) == [1.0]

    def post(i: int) -> float:
        model = MODELS[i % 2]
        meta = dict(META[model])
        if i % 4 < 2:  # half the requests are streams, so dima_stream_states moves too
            meta["stream_id"] = f"car-{i % 4}"
        t0 = time.perf_counter()
        r = httpx.post(f"{server.url}/plan", params={"model": model}, timeout=30,
                       **multipart(scene_jpegs[i % len(scene_jpegs)], meta))  # fmt: skip
        assert r.status_code == 200, r.text
        return time.perf_counter() - t0

    # two rounds a few scrapes apart, so rate() sees the counters grow between samples
    client_s = []
    with concurrent.futures.ThreadPoolExecutor(4) as pool:
        for _ in range(2):
            client_s += pool.map(post, range(24))
            time.sleep(1.5)

    raw = "histogram_quantile(0.95, sum by (le, model) (rate(dima_request_duration_seconds_bucket[30s])))"
    p95 = prometheus.wait_for("a finite p95 for tiny and base", lambda: prometheus.per_model(raw), deadline)
    # a quantile interpolates inside a bucket: at most the bound above the slowest request the client saw
    bound = LATENCY_BUCKETS[min(bisect.bisect_left(LATENCY_BUCKETS, max(client_s)), len(LATENCY_BUCKETS) - 1)]
    assert all(0 < p95[m] <= bound for m in MODELS), (p95, max(client_s))

    rule = 'dima:request_duration_seconds:p95_1m{mode="vision"}'
    recorded = prometheus.wait_for(f"{rule} for tiny and base", lambda: prometheus.per_model(rule), deadline)
    assert all(0 < recorded[m] <= bound for m in MODELS), recorded
    fps = prometheus.query("dima:frames:rate1m")
    assert fps.keys() == set(MODELS) and all(v > 0 for v in fps.values()), fps
    assert prometheus.query("dima:request_errors:ratio_1m") == {"tiny": 0.0, "base": 0.0}
    streams = prometheus.query("dima_stream_states")
    assert streams.keys() == set(MODELS) and all(v >= 1 for v in streams.values()), streams

    # every shipped rule ran against real series without an evaluation error (bad vector matching...)
    def evaluated():
        groups = prometheus.get("rules")["groups"]
        rules = [r for g in groups for r in g["rules"]]
        return rules if rules and all(r["health"] != "unknown" for r in rules) else None

    rules = prometheus.wait_for("every rule to be evaluated", evaluated, deadline)
    assert {r["name"] for r in rules} >= {"dima:request_duration_seconds:p99_1m", "DimaRequestLatencyHigh"}
    bad = {r["name"]: r.get("lastError") for r in rules if r["health"] != "ok"}
    assert not bad, bad
    # a ready service with a budget for each of its models: these must stay silent
    active = {a["labels"]["alertname"] for a in prometheus.get("alerts")["alerts"]}
    silent = {"DimaTargetDown", "DimaTargetMissing", "DimaNotReady", "DimaModelWithoutLatencyBudget",
              "DimaErrorRatioHigh"}  # fmt: skip
    assert not active & silent, active
