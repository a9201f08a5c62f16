"""What the load test watches besides latency: the server's own metrics, CPU, the machine.

The server's breakdown comes from ``/metrics`` scraped before and after a run: the deltas of the
histogram sums and counts give the mean decode, queue and inference time of exactly that run's
requests, whatever ran before. CPU is measured for the load generator too: on a small machine
the client competes with the server, and a saturated client reads as a slow server.
"""

from __future__ import annotations

import os
import platform
import resource
import time
from importlib import metadata

import httpx
from prometheus_client.parser import text_string_to_metric_families

Samples = dict[tuple[str, tuple[tuple[str, str], ...]], float]
PACKAGES = ("onnxruntime", "locust", "fastapi", "uvicorn", "httpx", "numpy", "pillow")


def scrape(url: str) -> Samples:
    text = httpx.get(f"{url}/metrics", timeout=10, trust_env=False).text
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for fam in text_string_to_metric_families(text)
        for s in fam.samples
    }


def summed(samples: Samples, name: str, **labels: str) -> float:
    return sum(
        v
        for (n, ls), v in samples.items()
        if n == name and all(dict(ls).get(k) == want for k, want in labels.items())
    )


def breakdown(before: Samples, after: Samples, model: str, mode: str = "vision") -> dict:
    """The server's view of one run of ``model`` in ``mode``: means in ms, batch size, counts by
    status code. Decoding is timed per model alone (a frame decodes the same in either mode)."""

    def delta(name: str, **labels: str) -> float:
        return summed(after, name, **labels) - summed(before, name, **labels)

    def mean_ms(hist: str, **labels: str) -> float | None:
        n = delta(f"{hist}_count", model=model, **labels)
        return delta(f"{hist}_sum", model=model, **labels) / n * 1e3 if n else None

    batches = delta("dima_batch_size_count", model=model, mode=mode)
    codes = {
        dict(ls)["code"]: 0.0
        for (n, ls) in after.items()
        if n == "dima_request_duration_seconds_count" and dict(ls).get("model") == model
    }
    codes = {
        c: delta("dima_request_duration_seconds_count", endpoint="/plan", model=model, mode=mode, code=c)
        for c in codes
    }
    failures = {dict(ls)["reason"]: 0.0 for (n, ls) in after.items() if n == "dima_request_failures_total"}
    failures = {r: delta("dima_request_failures_total", endpoint="/plan", reason=r) for r in failures}
    return {
        "request_ms": mean_ms("dima_request_duration_seconds", endpoint="/plan", mode=mode),
        "decode_ms": mean_ms("dima_decode_duration_seconds"),
        "queue_ms": mean_ms("dima_queue_duration_seconds", mode=mode),
        "inference_ms": mean_ms("dima_inference_duration_seconds", mode=mode),
        "mean_batch": delta("dima_batch_size_sum", model=model, mode=mode) / batches if batches else None,
        "batches": batches,
        "plans": delta("dima_frames_total", model=model, mode=mode),
        "codes": {c: int(n) for c, n in sorted(codes.items()) if n},
        "failures": {
            r: int(n) for r, n in sorted(failures.items()) if n
        },  # not per model: runs never overlap
    }


def wait_idle(url: str, timeout_s: float = 15.0) -> bool:
    """Wait until the server has no /plan in flight, so one run's stragglers never land in the next."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if summed(scrape(url), "dima_requests_in_flight", endpoint="/plan") == 0:
            return True
        time.sleep(0.1)
    return False


def proc_stat() -> tuple[float, float]:
    """(busy, total) jiffies of all CPUs from /proc/stat; (0, 0) where there is none."""
    try:
        with open("/proc/stat") as f:
            v = [float(x) for x in f.readline().split()[1:]]
    except OSError:
        return 0.0, 0.0
    idle = v[3] + (v[4] if len(v) > 4 else 0.0)  # idle + iowait
    return sum(v) - idle, sum(v)


def process_cpu(pid: int | None) -> float | None:
    if pid is None:
        return None
    try:
        import psutil  # optional (Locust depends on it); without it the server's CPU is not reported
    except ImportError:
        return None
    try:
        t = psutil.Process(pid).cpu_times()
    except psutil.Error:
        return None
    return t.user + t.system


def rusage(who: int) -> float:
    r = resource.getrusage(who)
    return r.ru_utime + r.ru_stime


class CpuMeter:
    """CPU over one run, in % of one core: the load generator (this process, or the children it
    waited for, i.e. the Locust subprocess), the server process, and all cores busy (of 100 %)."""

    def __init__(self, client: str, server_pid: int | None = None):
        self.who = resource.RUSAGE_CHILDREN if client == "children" else resource.RUSAGE_SELF
        self.server_pid = server_pid

    def __enter__(self):
        self.t, self.client, self.server = time.monotonic(), rusage(self.who), process_cpu(self.server_pid)
        self.stat = proc_stat()
        return self

    def __exit__(self, *exc):
        wall = max(time.monotonic() - self.t, 1e-9)
        server = process_cpu(self.server_pid)
        busy, total = (a - b for a, b in zip(proc_stat(), self.stat, strict=True))
        self.result = {
            "client_cpu_pct": 100 * (rusage(self.who) - self.client) / wall,
            "server_cpu_pct": None
            if server is None or self.server is None
            else 100 * (server - self.server) / wall,
            "machine_busy_pct": 100 * busy / total if total else None,
        }


def machine() -> dict:
    model = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            model = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), model)
    except OSError:
        pass
    versions = {}
    for pkg in PACKAGES:
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    return {
        "cpus": os.cpu_count(),
        "cpus_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count(),
        "cpu_model": model,
        "load_avg_1m_at_start": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "platform": platform.platform(),
        "python": platform.python_version(),
        "packages": versions,
    }
