"""``python -m loadtest fleet [--replicas 3] [--model tiny] [--streams 12] [--duration 20s]
[--pin] [--frame-size 450x800] [--json FILE]``: a fleet's throughput beside one replica's, in one run.

Starts ``--replicas`` dima-serve processes (one ONNX Runtime thread each, as a pod of one core runs)
and HAProxy in front of them (``loadtest.haproxy``: hashing on ``X-Stream-Id``), then drives the
same closed loop twice, never overlapping: ``--streams`` vehicles, each sending its next camera
keyframe as soon as the last is answered, first all at replica ``r1`` directly, then all at
HAProxy. For each run it prints frames per second, p50 and p99, errors, and the CPU each process
used over the run (the load generator, HAProxy, every replica; % of one core) with the machine's
busy share; then the fleet's throughput over the one replica's. A replica's throughput is bounded
by its cores: on a machine with fewer free cores than replicas the ratio measures the machine,
and the report says so when the fleet run kept the machine busy. ``--pin`` confines replica ``rK``
to one core (the K-th usable core, round robin), as a one-CPU pod's limit does: then the one-replica
run has one core and the fleet up to one a replica, so the ratio shows how the fleet scales per core
on a machine with fewer cores than a fleet needs (the load generator and HAProxy stay unpinned).

Exit 0 when both runs were measured, 1 when a run answered no frame, 2 on bad input (haproxy not
installed, a model not in ``--model-dir``, fewer streams than replicas).
"""

from __future__ import annotations

import json
import os
import resource
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import httpx
from tqdm import tqdm

from loadtest import haproxy
from loadtest.frames import Bodies, add_frames_args, chosen_frames, frames_label, load_keyframes
from loadtest.observe import machine, proc_stat, process_cpu, rusage, wait_idle
from loadtest.server import launch, unused_port
from loadtest.stats import summarize

BUSY_PCT = 90.0  # the machine's busy share above which the cores, not the fleet, set the ratio


class Refused(Exception):
    """Input the run cannot work with; the message is for the user."""


def add_parser(sub) -> None:
    from loadtest.cli import duration, positive  # cli imports this module

    s = sub.add_parser("fleet", help="throughput of replicas behind HAProxy beside one replica's",
                       description=__doc__)  # fmt: skip
    s.add_argument("--replicas", type=positive(int), default=3, help="dima-serve processes (default 3)")
    s.add_argument("--model", default="tiny", help="the model every replica serves (default tiny)")
    s.add_argument("--model-dir", type=Path, default=Path("artifacts"), help="the models' folder")
    s.add_argument("--streams", type=positive(int), default=12, help="vehicles in the closed loop")
    s.add_argument("--duration", type=duration, default=20.0, help="per run (default 20s)")
    s.add_argument("--ort-threads", type=positive(int), default=1, help="ONNX Runtime threads a replica")
    s.add_argument("--pin", action="store_true", help="confine each replica to one core, round robin")
    add_frames_args(s, (450, 800))
    s.add_argument("--json", type=Path, help="also write the figures here")


@dataclass
class Run:
    target: str  # "one replica" or "fleet"
    fps: float
    p50_ms: float | None
    p99_ms: float | None
    requests: int
    errors: dict[str, int]
    cpu_pct: dict[str, float | None]  # % of one core over the run, by process
    machine_busy_pct: float | None


def check(args) -> str:
    """The haproxy binary, once the flags are known to work."""
    binary = haproxy.find("haproxy")
    if binary is None:
        raise Refused("haproxy is not installed: apt-get install -y --no-install-recommends haproxy")
    if not (args.model_dir / args.model / "planner.onnx").is_file():
        raise Refused(f"no model {args.model!r} in {args.model_dir} (no {args.model}/planner.onnx)")
    if args.streams < args.replicas:
        raise Refused(f"--streams {args.streams} cannot load {args.replicas} replicas: one stream "
                      "stays on one replica")  # fmt: skip
    if args.replicas > (os.cpu_count() or 1) * 8:
        raise Refused(f"--replicas {args.replicas} on {os.cpu_count()} cores is not a measurement")
    return binary


def replica_cores(replicas: int, pin: bool) -> dict[str, set[int] | None]:
    """The cores each replica ``rK`` may use: one apiece, round robin over the usable ones, with
    ``pin``; otherwise all of them (None)."""
    usable = sorted(os.sched_getaffinity(0))
    return {f"r{i + 1}": ({usable[i % len(usable)]} if pin else None) for i in range(replicas)}


def drive(url: str, bodies: Bodies, model: str, stream: str, until: float, rows: list) -> None:
    """One vehicle, back to back until ``until``: keyframes in order, a new stream id (so a new
    hash) per lap, since a lap's first keyframe starts over in time."""
    with httpx.Client(base_url=url, timeout=30, trust_env=False) as client:
        n = 0
        while time.monotonic() < until:
            k, lap = n % len(bodies), n // len(bodies)
            sid = f"{stream}-lap{lap}"
            headers = {"content-type": bodies.content_type, "x-stream-id": sid}
            t0 = time.monotonic()
            try:
                r = client.post(f"/plan?model={model}", content=bodies.body(k, sid), headers=headers)
                status = r.status_code
            except httpx.TransportError:
                status = 0
            rows.append([t0, time.monotonic() - t0, status, k, None, None, None])
            n += 1


def closed_loop(url: str, target: str, args, bodies: Bodies, pids: dict[str, int]) -> Run:
    rows: list[list] = []
    cpu0 = {name: process_cpu(pid) for name, pid in pids.items()}
    self0, stat0 = rusage(resource.RUSAGE_SELF), proc_stat()
    start = time.monotonic()
    until = start + args.duration
    vehicle = lambda i: (url, bodies, args.model, f"{target[:3]}-v{i}", until, rows)  # noqa: E731
    threads = [threading.Thread(target=drive, args=vehicle(i)) for i in range(args.streams)]
    for t in threads:
        t.start()
    fmt = "{desc}: {bar} {n:.0f}/{total:.0f} s{postfix}"
    with tqdm(total=round(args.duration), desc=f"{target}: {args.streams} vehicles", bar_format=fmt,
              leave=False, file=sys.stderr) as bar:  # fmt: skip
        while any(t.is_alive() for t in threads):
            bar.n = min(bar.total, round(time.monotonic() - start))
            bar.set_postfix(frames=sum(r[2] == 200 for r in rows))
            time.sleep(0.25)
    wall = time.monotonic() - start
    cpu = {"load generator": 100 * (rusage(resource.RUSAGE_SELF) - self0) / wall}
    for name, pid in pids.items():
        now = process_cpu(pid)
        cpu[name] = None if now is None or cpu0[name] is None else 100 * (now - cpu0[name]) / wall
    busy, total = (a - b for a, b in zip(proc_stat(), stat0, strict=True))
    done = [r for r in rows if r[0] + r[1] <= until]  # answered within the window
    s = summarize(done, args.duration)
    lat = s["latency_ms"] or {}
    return Run(target, s["fps"], lat.get("p50"), lat.get("p99"), s["requests"], s["errors"], cpu,
               100 * busy / total if total else None)  # fmt: skip


def table(runs: list[Run]) -> str:
    names = list(runs[0].cpu_pct)
    head = ["run", "frames/s", "p50 ms", "p99 ms", "errors", *(f"CPU {n} %" for n in names), "machine busy %"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    num = lambda v: "-" if v is None else f"{v:.1f}"  # noqa: E731
    for r in runs:
        errors = ", ".join(f"{k}: {v}" for k, v in r.errors.items()) or "none"
        cells = [r.target, f"{r.fps:.2f}", num(r.p50_ms), num(r.p99_ms), errors,
                 *(num(r.cpu_pct[n]) for n in names), num(r.machine_busy_pct)]  # fmt: skip
        out.append("| " + " | ".join(cells) + " |")
    return "\n".join(out)


def measure(args, binary: str, bodies: Bodies, tmp: Path) -> list[Run]:
    procs, pids, urls = [], {}, {}
    try:
        # one at a time: a replica loading beside another is slower
        for name, cpus in replica_cores(args.replicas, args.pin).items():
            extra = ["--replica", name, "--decode_threads", "1", "--warmup_runs", "3"]
            proc, urls[name] = launch(args.model_dir, [args.model], args.ort_threads, extra=extra, cpus=cpus)
            procs.append(proc)
            pids[name] = proc.pid
        port, stats_port = unused_port(), unused_port()
        servers = {name: url.removeprefix("http://") for name, url in urls.items()}
        (tmp / "haproxy.cfg").write_text(haproxy.config(port, stats_port, servers))
        balancer = haproxy.start(binary, tmp / "haproxy.cfg", tmp / "haproxy.log")
        procs.append(balancer)
        _wait_up(f"http://127.0.0.1:{stats_port}", list(urls), balancer, tmp / "haproxy.log")
        pids = {"haproxy": balancer.pid} | pids
        runs = [closed_loop(urls["r1"], "one replica", args, bodies, pids)]
        for url in urls.values():  # the first run's stragglers never land in the second
            wait_idle(url)
        runs.append(closed_loop(f"http://127.0.0.1:{port}", "fleet", args, bodies, pids))
        return runs
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(15)
            except Exception:
                p.kill()


def _wait_up(stats_url: str, names: list[str], proc, log: Path, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise Refused(f"haproxy exited ({proc.returncode}): {log.read_text()[-1000:]}")
        try:
            rows = haproxy.stats(httpx.get(f"{stats_url}/stats;csv", timeout=2, trust_env=False).text)
            if all(rows.get(n, {}).get("status") == "UP" for n in names):
                return
        except httpx.TransportError:
            pass  # not listening yet
        time.sleep(0.1)
    raise Refused(f"HAProxy did not see {len(names)} replicas up within {timeout_s:.0f} s")


def main(args) -> int:
    try:
        binary = check(args)
        bodies = Bodies(load_keyframes(chosen_frames(args)))
        with tempfile.TemporaryDirectory(prefix="dima-fleet-") as tmp:
            runs = measure(args, binary, bodies, Path(tmp))
    except (Refused, RuntimeError) as err:  # RuntimeError: a replica that did not start (launch)
        print(f"python -m loadtest fleet: error: {err}", file=sys.stderr)
        return 2
    one, fleet = runs
    ratio = fleet.fps / one.fps if one.fps else None
    host = machine()
    cores = replica_cores(args.replicas, args.pin)
    pinned = "; " + ", ".join(f"{n} on core {min(c)}" for n, c in cores.items()) if args.pin else ""
    print(f"{args.model}: {args.replicas} replicas behind HAProxy, {args.streams} vehicles in a closed loop, "
          f"{args.duration:g} s a run, {frames_label(args)}; "
          f"{host['cpus_usable']} usable cores ({host['cpu_model']}){pinned}")  # fmt: skip
    print(table(runs))
    if ratio is not None:
        # pinned, a replica has one core, so the fleet can add at most the cores its replicas cover
        ideal = len({min(c) for c in cores.values()}) if args.pin else args.replicas
        print(f"fleet / one replica: {ratio:.2f}x frames per second (ideal {ideal}x)")
    if fleet.machine_busy_pct is not None and fleet.machine_busy_pct >= BUSY_PCT:
        cores = host["cpus_usable"]
        print(f"the machine was {fleet.machine_busy_pct:.0f}% busy in the fleet run: its {cores} cores,"
              " shared by the load generator, HAProxy and the replicas, cap the ratio, not the "
              "fleet (the CPU columns say where they went)")  # fmt: skip
    if args.json:
        figures = {"runs": [asdict(r) for r in runs], "ratio": ratio, "machine": host,
                   "replicas": args.replicas, "streams": args.streams, "pinned": args.pin}  # fmt: skip
        args.json.write_text(json.dumps(figures, indent=1))
    return 0 if one.fps and fleet.fps else 1
