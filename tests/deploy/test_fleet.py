"""A real fleet: three ``dima-serve`` replicas (Tiny) behind a real HAProxy that hashes on
``X-Stream-Id`` (consistent hashing, ``/readyz`` health checks), scraped by a real Prometheus that
evaluates the shipped recording rules.

Six vehicles drive one scene's keyframes (camera JPEGs) at 2 Hz, timestamps 0.5 s apart. Each stream
must stay on one replica (``X-Served-By``) and fuse its previous frame, and the streams must spread.
Then the replica holding the most streams gets SIGTERM while one of its requests is in flight: that
request is still answered (the drain), HAProxy takes the replica out within a second (``/readyz``
turns 503 at once), its streams move and plan afresh exactly once on their new replica, the other
streams do not move (consistent hashing), no request fails, and the replica exits within its grace.
Last, Prometheus' recording rules give the fleet's FPS and p95, from three instances' series, and
the query prometheus-adapter runs for the HPA's metric (``deploy/k8s``) gives each pod its rate.

Needs ``haproxy`` and ``prometheus`` (Debian's packages, which ``.ci/run`` installs); without them it
fails and says what to install.
"""

import bisect
import io
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from itertools import takewhile
from pathlib import Path

import httpx
import pytest
import yaml
from PIL import Image

from loadtest import haproxy
from loadtest.frames import Bodies, Keyframe, camera_frames, load_keyframes
from service.metrics import LATENCY_BUCKETS
from tests.service.conftest import free_port, wait_for

ROOT = Path(__file__).resolve().parents[2]
RECORDING = ROOT / "deploy" / "prometheus" / "recording.yml"
K8S = ROOT / "deploy" / "k8s"
NAMESPACE = "dima"  # the target labels the Prometheus Operator gives a pod's series
REPLICAS = ("r1", "r2", "r3")
STREAMS = [f"vehicle-{i}" for i in range(6)]
FRAME_SIZE = (225, 400)  # camera-shaped JPEGs small enough to render in seconds (~150 KB a request)
PERIOD_S = 0.5  # 2 Hz keyframes: the rate the planner is trained on, and the timestamps' spacing
FIRST_PHASE = range(0, 4)  # keyframes sent before the kill phase (the streams' homes are learnt)
KILL_PHASE = range(4, 10)
KILL_AT = 5  # the victim's first stream has this keyframe in flight at the SIGTERM
GRACE_S = 3.0
IN_FLIGHT = re.compile(r'^dima_requests_in_flight\{endpoint="/plan"\} (\S+)$', re.MULTILINE)


def binary(name: str, package: str) -> str:
    """The tool's path; a missing one fails the test (``.ci/run`` installs it), never skips it."""
    found = haproxy.find(name)
    if found is None:
        pytest.fail(f"{name} is not installed: apt-get install -y --no-install-recommends {package}")
    return found


class Proc:
    """A subprocess with its output in a log file (a full pipe would block it), in a session of its
    own with no stdin: HAProxy pauses its listeners on the terminal's job-control signals."""

    def __init__(self, name: str, cmd: list[str], log: Path, env: dict | None = None):
        self.name, self.log = name, log
        with open(log, "w") as out:
            self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                         cwd=ROOT, env=env, start_new_session=True)  # fmt: skip

    def tail(self, lines: int = 15) -> str:
        return f"--- {self.name} ({self.log}):\n" + "\n".join(self.log.read_text().splitlines()[-lines:])

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


class Replica(Proc):
    def __init__(self, name: str, tmp: Path):
        self.port = free_port()
        self.url, self.target = f"http://127.0.0.1:{self.port}", f"127.0.0.1:{self.port}"
        script = Path(sys.executable).with_name("dima-serve")  # the console entry, as deployed
        entry = [str(script)] if script.is_file() else [sys.executable, "-m", "service"]
        cmd = [*entry, "--port", str(self.port), "--replica", name, "--model_dir", str(ROOT / "artifacts"),
               "--models", '["tiny"]', "--ort_threads", "1", "--decode_threads", "1", "--warmup_runs", "1",
               "--drain_grace_s", str(GRACE_S)]  # fmt: skip
        super().__init__(name, cmd, tmp / f"{name}.log", os.environ | {"OMP_NUM_THREADS": "1"})

    def in_flight(self, http: httpx.Client) -> float:
        m = IN_FLIGHT.search(http.get(f"{self.url}/metrics").text)
        return float(m[1]) if m else 0.0


@dataclass
class Fleet:
    replicas: dict[str, Replica]
    url: str  # HAProxy's frontend
    stats_url: str
    prometheus: str
    http: httpx.Client  # one client for the polls: a new one per call costs ~100 ms (its TLS context)

    def stats(self) -> dict[str, dict]:
        """HAProxy's CSV stats of backend ``dima``: {server name or BACKEND: row}."""
        return haproxy.stats(self.http.get(f"{self.stats_url}/stats;csv").text)

    def query(self, expr: str) -> list[dict]:
        r = self.http.get(f"{self.prometheus}/api/v1/query", params={"query": expr})
        assert r.status_code == 200 and r.json()["status"] == "success", r.text
        return r.json()["data"]["result"]


def poll(what: str, check, timeout_s: float, every_s: float = 0.2):
    """``check()`` until truthy (transport errors count as not yet); fail with its last answer."""
    deadline, last = time.monotonic() + timeout_s, None
    while time.monotonic() < deadline:
        try:
            last = check()
            if last:
                return last
        except httpx.TransportError as err:  # not listening yet: an exception is truthy, not an answer
            last = err
        time.sleep(every_s)
    pytest.fail(f"timed out after {timeout_s:.0f} s waiting for {what}; last: {last!r}")


@pytest.fixture(scope="module")
def bodies(tmp_path_factory):
    return Bodies(load_keyframes(camera_frames("val", 0, FRAME_SIZE, root=tmp_path_factory.mktemp("frames"))))


@pytest.fixture(scope="module")
def large_bodies(bodies):
    """The same keyframes as PNG: the same pixels (lossless), in a body over HAProxy's buffer.
    HAProxy holds a body that fits its buffer until it has all of it (for its L7 retries), so only
    a larger one reaches a replica while its upload is still under way."""
    frames = [Keyframe({c: _png(j) for c, j in f.images.items()}, f.meta, "png") for f in bodies.keyframes]
    large = Bodies(frames)
    assert len(large.body(KILL_AT, "")) > 2 * haproxy.BUFSIZE
    return large


def _png(jpeg: bytes) -> bytes:
    out = io.BytesIO()
    with Image.open(io.BytesIO(jpeg)) as im:
        im.save(out, format="PNG")
    return out.getvalue()


@pytest.fixture
def fleet(tmp_path):
    balancer, prometheus = binary("haproxy", "haproxy"), binary("prometheus", "prometheus")
    procs: list[Proc] = []
    http = httpx.Client(timeout=5, trust_env=False)
    try:
        replicas = {}
        for name in REPLICAS:
            procs.append(replicas.setdefault(name, Replica(name, tmp_path)))
        for r in replicas.values():  # loading in parallel; each waits for its own /readyz
            assert r.proc.poll() is None and wait_for(r.url, timeout_s=90), r.tail()
        port, stats_port, prom_port = free_port(), free_port(), free_port()
        cfg = tmp_path / "haproxy.cfg"
        cfg.write_text(haproxy.config(port, stats_port, {r.name: r.target for r in replicas.values()}))
        procs.append(Proc("haproxy", [balancer, "-db", "-f", str(cfg)], tmp_path / "haproxy.log"))
        config = {  # JSON is YAML
            "global": {"scrape_interval": "1s", "evaluation_interval": "1s"},
            "rule_files": [str(RECORDING)],
            "scrape_configs": [
                {
                    "job_name": "dima",
                    "static_configs": [
                        {"targets": [r.target], "labels": {"namespace": NAMESPACE, "pod": r.name}}
                        for r in replicas.values()
                    ],
                }
            ],  # fmt: skip
        }
        (tmp_path / "prometheus.yml").write_text(json.dumps(config))
        procs.append(Proc("prometheus", [prometheus, f"--config.file={tmp_path / 'prometheus.yml'}",
                                         f"--storage.tsdb.path={tmp_path / 'tsdb'}",
                                         f"--web.listen-address=127.0.0.1:{prom_port}"],
                          tmp_path / "prometheus.log"))  # fmt: skip
        fleet = Fleet(replicas, f"http://127.0.0.1:{port}", f"http://127.0.0.1:{stats_port}",
                      f"http://127.0.0.1:{prom_port}", http)  # fmt: skip
        up = lambda: all(fleet.stats()[n]["status"] == "UP" for n in REPLICAS)  # noqa: E731
        poll("HAProxy to see three replicas up", up, 30)
        # its API answers 503 until the TSDB is open: /-/ready says when
        poll("Prometheus to start", lambda: http.get(f"{fleet.prometheus}/-/ready").status_code == 200, 60)
        # scraped before any traffic, so the first counts are there for rate()
        poll("Prometheus to scrape three replicas", lambda: len(fleet.query('up{job="dima"} == 1')) == 3, 60)
        yield fleet
    except BaseException:
        print("\n".join(p.tail() for p in procs), file=sys.stderr)
        raise
    finally:
        for p in procs:
            p.stop()
        http.close()


@dataclass
class Answer:
    k: int
    sent: float
    done: float
    status: int
    replica: str | None
    why: str | None  # previous_frame: fused, first_frame, ...

    @property
    def fused(self) -> bool:
        return self.why == "fused"


@dataclass
class Hold:
    """A keyframe sent from ``bodies`` whose upload stops halfway until ``until`` is set."""

    bodies: Bodies
    until: threading.Event


def paused(body: bytes, until: threading.Event):
    """The body in two halves, the second once ``until`` is set: a slow uplink, mid-upload."""
    yield body[: len(body) // 2]
    until.wait(10)
    yield body[len(body) // 2 :]


def drive(url: str, bodies: Bodies, stream: str, frames: range, start: float, on_send=None) -> list[Answer]:
    """One vehicle: keyframe k is due at ``start + (k - first) * PERIOD_S``, stamped ``k * PERIOD_S``;
    the stream id travels in the header only, as a balancer reads it. ``on_send(k)`` may return a
    ``Hold`` for that keyframe."""
    out = []
    with httpx.Client(base_url=url, timeout=30, trust_env=False) as client:
        for k in frames:
            time.sleep(max(0.0, start + (k - frames[0]) * PERIOD_S - time.monotonic()))
            hold = on_send(k) if on_send else None
            source = hold.bodies if hold else bodies
            body = source.body(k, "", meta=source.keyframes[k].meta | {"timestamp": k * PERIOD_S})
            headers = {"content-type": source.content_type, "content-length": str(len(body))}
            headers["x-stream-id"] = stream
            sent = time.monotonic()
            content = paused(body, hold.until) if hold else body
            r = client.post("/plan?model=tiny", content=content, headers=headers)
            why = r.json().get("previous_frame") if r.status_code == 200 else r.text[:200]
            out.append(Answer(k, sent, time.monotonic(), r.status_code, r.headers.get("x-served-by"), why))
    return out


def run_phase(fleet: Fleet, bodies: Bodies, frames: range, offsets: dict, on_send=None, during=None) -> dict:
    """Every stream drives ``frames`` from its offset; ``during()`` runs meanwhile in this thread."""
    start = time.monotonic() + 0.1
    with ThreadPoolExecutor(len(STREAMS)) as pool:
        futures = {}
        for s in STREAMS:
            hook = (lambda k, s=s: on_send(s, k)) if on_send else None
            futures[s] = pool.submit(drive, fleet.url, bodies, s, frames, start + offsets[s], hook)
        if during:
            during()
        return {s: f.result() for s, f in futures.items()}


def test_a_fleet_keeps_streams_on_their_replica_and_survives_a_drain(bodies, large_bodies, fleet):
    # -- phase 1: the streams find their replicas
    even = {s: i * PERIOD_S / len(STREAMS) for i, s in enumerate(STREAMS)}
    first = run_phase(fleet, bodies, FIRST_PHASE, even)
    for s, answers in first.items():
        assert [a.status for a in answers] == [200] * len(FIRST_PHASE), (s, answers)
        assert len({a.replica for a in answers}) == 1, (s, answers)  # the hash keeps the stream home
        assert [a.why for a in answers] == ["first_frame"] + ["fused"] * (len(FIRST_PHASE) - 1), (s, answers)
    home = {s: answers[0].replica for s, answers in first.items()}
    load = {r: [s for s in STREAMS if home[s] == r] for r in REPLICAS}
    assert len([r for r in REPLICAS if load[r]]) > 1, load

    # -- phase 2: SIGTERM the busiest replica while its first stream's keyframe KILL_AT is in flight
    # there, by construction: that upload (over HAProxy's buffer, so it goes on to the victim as it
    # comes) stops halfway; once the victim has admitted it, the signal; once the victim drains, the
    # rest of the body. That stream sends first; the others 0.25-0.45 s after it, by when HAProxy's
    # check (every CHECK_MS) has taken the victim out, so no request should meet its 503.
    victim_name = max(REPLICAS, key=lambda r: len(load[r]))
    victim, moved = fleet.replicas[victim_name], load[victim_name]
    rest = [s for s in STREAMS if s != moved[0]]
    offsets = {moved[0]: 0.0} | {s: 0.25 + 0.2 * j / len(rest) for j, s in enumerate(rest)}
    sending, release = threading.Event(), threading.Event()
    marks: dict = {}

    def on_send(stream: str, k: int) -> Hold | None:
        if stream == moved[0] and k == KILL_AT:
            sending.set()
            return Hold(large_bodies, release)
        return None

    def kill() -> None:
        assert sending.wait(10), "the victim's stream never sent its keyframe"
        try:  # admitted once the victim counts it: the gauge moves past the door's drain check
            admitted = lambda: victim.in_flight(fleet.http)  # noqa: E731
            marks["gauge"] = poll("the upload in flight at the victim", admitted, 5, 0.005)
            marks["kill"] = time.monotonic()
            victim.proc.send_signal(signal.SIGTERM)
            draining = lambda: fleet.http.get(f"{victim.url}/readyz").status_code == 503  # noqa: E731
            poll("the victim to begin its drain", draining, 2, 0.005)
        finally:
            release.set()
        out = lambda: fleet.stats()[victim_name]["status"] != "UP"  # noqa: E731
        poll("HAProxy to take the victim out", out, 2, 0.005)
        marks["out"] = time.monotonic()
        victim.proc.wait(GRACE_S + 10)
        marks["exit"] = time.monotonic()

    second = run_phase(fleet, bodies, KILL_PHASE, offsets, on_send, kill)
    stats = fleet.stats()
    seen = {k: stats["BACKEND"][k] for k in ("wretr", "wredis")} | {
        f"{n}_5xx": stats[n]["hrsp_5xx"] for n in REPLICAS
    }
    print(f"\nfleet: victim {victim_name} held {moved}; out of HAProxy {marks['out'] - marks['kill']:.3f} s "
          f"after SIGTERM, exited after {marks['exit'] - marks['kill']:.3f} s; HAProxy {seen}")  # fmt: skip

    failed = {s: [a for a in answers if a.status != 200] for s, answers in second.items()}
    assert not any(failed.values()), (failed, marks, seen)
    assert marks["exit"] - marks["kill"] < GRACE_S, marks
    assert victim.proc.returncode in (0, -signal.SIGTERM), victim.tail()
    assert marks["out"] - marks["kill"] < 1.0, marks  # the health check saw /readyz 503 at once
    # admitted before the signal, answered after it, by the victim, with its state fused: the drain
    held = next(a for a in second[moved[0]] if a.k == KILL_AT)
    assert held.sent < marks["kill"] < held.done and held.replica == victim_name and held.fused, (held, marks)
    for s, answers in second.items():
        if s not in moved:  # consistent hashing: only the victim's streams move
            assert {a.replica for a in answers} == {home[s]} and all(a.fused for a in answers), (s, answers)
            continue
        # by replica, not by send time: a keyframe sent just before the signal may reach the victim
        # after it and be redispatched by HAProxy (its wredis), as a slow host made one in CI
        before = list(takewhile(lambda a: a.replica == victim_name, answers))
        after = answers[len(before) :]
        assert all(a.fused for a in before) and all(a.sent < marks["out"] for a in before), (s, answers)
        new = after[0].replica
        assert new not in (None, victim_name) and {a.replica for a in after} == {new}, (s, answers, seen)
        # a fresh start once on the new replica, then fused again from the next keyframe
        assert [a.why for a in after] == ["first_frame"] + ["fused"] * (len(after) - 1), (s, answers, seen)

    # -- Prometheus: per-instance counters agree with the answers; the rules give fleet FPS and p95
    answered = [a for phase in (first, second) for answers in phase.values() for a in answers]
    by_replica = {r: sum(a.replica == r for a in answered) for r in REPLICAS}
    instance = {rep.target: name for name, rep in fleet.replicas.items()}

    def counted() -> dict[str, float]:
        res = fleet.query('max_over_time(dima_frames_total{model="tiny", mode="vision"}[5m])')
        return {instance[s["metric"]["instance"]]: float(s["value"][1]) for s in res}

    def survivors_scraped():
        c = counted()
        return c if all(c.get(r) == by_replica[r] for r in REPLICAS if r != victim_name) else None

    frames = poll("the survivors' frame counters to match the answers", survivors_scraped, 20)
    # three instances scraped (all up before the traffic: the fixture), the victim now seen down
    ups = {instance[s["metric"]["instance"]]: float(s["value"][1]) for s in fleet.query('up{job="dima"}')}
    assert ups == {r: float(r != victim_name) for r in REPLICAS}, ups

    def recorded(expr: str):
        values = [float(s["value"][1]) for s in fleet.query(f'{expr}{{model="tiny", mode="vision"}}')]
        return values[0] if len(values) == 1 and math.isfinite(values[0]) else None

    fps = poll("the fleet's FPS", lambda: recorded("dima:frames:rate1m"), 20)
    p95 = poll("the fleet's p95", lambda: recorded("dima:request_duration_seconds:p95_1m"), 20)
    # six vehicles at 2 Hz, averaged over a minute that holds the whole run: above 0, at most 12/s
    assert 0 < fps <= 2 * len(STREAMS) * 1.05, fps
    slowest = max(a.done - a.sent for a in answered)
    bound = LATENCY_BUCKETS[min(bisect.bisect_left(LATENCY_BUCKETS, slowest), len(LATENCY_BUCKETS) - 1)]
    assert 0 < p95 <= bound, (p95, slowest)  # a quantile interpolates inside the bucket of the slowest
    errors = poll("the fleet's 5xx ratio", lambda: recorded("dima:request_errors:ratio_1m") is not None, 5)
    assert recorded("dima:request_errors:ratio_1m") == 0.0, errors
    # the HPA's metric, as prometheus-adapter computes it from these series, one value per pod
    per_pod = poll("the HPA's per-pod metric", lambda: hpa_metric(fleet), 20)
    assert all(per_pod.get(r, 0) > 0 for r in REPLICAS if r != victim_name), per_pod
    print(f"fleet: {len(answered)} answers {by_replica}, Prometheus counted {frames}; "
          f"fleet FPS (1 m) {fps:.2f}, p95 {p95 * 1e3:.1f} ms; HPA metric by pod {per_pod}")  # fmt: skip


def hpa_metric(fleet: Fleet) -> dict[str, float] | None:
    """The HPA's metric by pod: the adapter's rule for it (``values.yaml``), its series query and
    its metrics query filled in as the adapter fills them for this namespace's pods."""
    (metric,) = yaml.safe_load((K8S / "base" / "hpa.yaml").read_text())["spec"]["metrics"]
    rules = yaml.safe_load((K8S / "prometheus-adapter" / "values.yaml").read_text())["rules"]["custom"]
    (rule,) = [r for r in rules if r["name"]["as"] == metric["pods"]["metric"]["name"]]
    # the adapter discovers the series through the series API (stale ones too: the victim's)
    found = fleet.http.get(f"{fleet.prometheus}/api/v1/series", params={"match[]": rule["seriesQuery"]})
    if {s["pod"] for s in found.json()["data"]} != set(REPLICAS):
        return None
    series = re.match(r"^(\w+)\{", rule["seriesQuery"])[1]
    pods = "|".join(REPLICAS)
    query = (rule["metricsQuery"].replace("<<.Series>>", series).replace("<<.GroupBy>>", "pod")
             .replace("<<.LabelMatchers>>", f'namespace="{NAMESPACE}",pod=~"{pods}"'))  # fmt: skip
    return {s["metric"]["pod"]: float(s["value"][1]) for s in fleet.query(query)} or None
