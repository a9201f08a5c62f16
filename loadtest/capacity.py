"""``python -m loadtest capacity --url URL [--model tiny] [--slo-ms 100] [--step-s 5] [--vehicles 100]
[--hz 2] [--headroom 0.7] [--pin-client CPUS]``: one replica's capacity, and the fleet it takes to
serve N vehicles.

Against a running dima-serve, a search over open-loop rates (real camera JPEGs, latency from each
request's due time, as ``compare``'s open loop): start near what the server does one request at a
time, double while a step passes, then bisect between the highest pass and the lowest failure.
A step passes when every request is answered 200 and p99 stays under ``--slo-ms``; its row (rate,
achieved rate, p50, p99, CPU per request, errors) is printed as it ends. The capacity is the highest
rate that passed; the fleet for ``--vehicles`` each sending ``--hz`` frames a second is
``ceil(vehicles * hz / (capacity * headroom))`` replicas, so each runs at ``--headroom`` of what
it was measured to take (room for uneven stream hashing, bursts and a replica draining).
Exit 0 with a fleet size, 1 if no rate down to ``--min-rate`` met the SLO, 2 on bad input (an
unreachable or unready server, a model it does not serve, CPUs to pin to that are not there).

CPU per request, in each row and for the step at the capacity: the server's from its own
``process_cpu_seconds_total`` on ``/metrics`` (scraped before and after the step; ``-`` for a server
that does not export it), the load generator's from ``getrusage`` of this process, each over the
requests answered in the step. Server CPU ms/req x achieved rate near 1000 per core it may use
means the server is CPU-bound at that rate; a client near it means the client is the bottleneck.
The report ends with the ``service.profile --frames`` command that measures the stages' floors on
the very frames sent: floors of other frames would set this CPU against another decode's cost.

Throughput at saturation on a multi-core host: give the server and the load generator their own
cores, so the capacity is the server's and not what the client left it. E.g. on two cores::

    taskset -c 0 .venv/bin/python -m service --ort_threads 1 ...     # the server on CPU 0
    .venv/bin/python -m loadtest capacity --url http://127.0.0.1:8000 --pin-client 1

``--pin-client CPUS`` (``1``, ``1,3``, ``2-3``) pins this process to those CPUs before any load; on
a two-core host the server then has exactly one core. Without pinning the two share the machine,
and the capacity is a lower bound.
"""

from __future__ import annotations

import argparse
import math
import os
import resource
import shlex
import statistics
import sys
import time
from dataclasses import dataclass

import httpx
from tqdm import tqdm

from loadtest.frames import Bodies, add_frames_args, chosen_frames, frames_label, load_keyframes
from loadtest.observe import Samples, rusage, scrape, summed, wait_idle
from loadtest.openloop import run_open_loop
from loadtest.server import served_settings
from loadtest.stats import summarize

GROWTH = 2.0  # per passing step until the first failure
CLOSE_ENOUGH = 1.1  # bisect until the lowest failure is within 10 % of the highest pass
SERVER_CPU = "process_cpu_seconds_total"  # prometheus_client's ProcessCollector, in dima-serve too
SHOWN = ("ort_threads", "decode_threads", "max_batch", "max_batch_delay_ms", "queue_size", "deadline_ms")


class Refused(Exception):
    """Input the search cannot run with; the message is for the user."""


def cpu_list(text: str) -> set[int]:
    """``1``, ``1,3``, ``2-3`` (taskset -c's syntax) -> the CPU numbers; whether they exist is pin's."""
    cpus: set[int] = set()
    try:
        for part in text.split(","):
            lo, dash, hi = part.strip().partition("-")
            first = int(lo)
            last = int(hi) if dash else first
            if first < 0 or last < first:
                raise ValueError
            cpus.update(range(first, last + 1))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected CPUs as 1, 1,3 or 2-3, got {text!r}") from None
    return cpus


def cpus_text(cpus: set[int]) -> str:
    return ",".join(map(str, sorted(cpus)))


def add_parser(sub) -> None:
    from loadtest.cli import positive  # the CLI's own parsers; cli imports this module

    s = sub.add_parser("capacity", help="one replica's highest rate within a p99 SLO, and the fleet size",
                       description=__doc__)  # fmt: skip
    s.add_argument("--url", required=True, help="the running service, e.g. http://127.0.0.1:8000")
    s.add_argument("--allow-remote", action="store_true", help="let --url name a host that is not loopback")
    s.add_argument("--model", default="tiny", help="a model the server serves (default tiny)")
    s.add_argument("--slo-ms", type=positive(float), default=100.0, help="p99 latency budget (default 100)")
    s.add_argument("--step-s", type=positive(float), default=5.0, help="seconds of load per rate tried")
    s.add_argument("--max-steps", type=positive(int), default=8, help="rates tried at most (default 8)")
    s.add_argument("--start-rate", type=positive(float), help="first rate (default: sequential rate / 2)")
    s.add_argument("--min-rate", type=positive(float), default=0.5, help="give up below this req/s")
    s.add_argument("--max-rate", type=positive(float), default=500.0, help="never try above this req/s")
    s.add_argument("--streams", type=positive(int), default=4, help="vehicles the measured load spreads over")
    s.add_argument("--vehicles", type=positive(int), default=100, help="the fleet's vehicles (default 100)")
    s.add_argument("--hz", type=positive(float), default=2.0, help="frames a second per vehicle (default 2)")
    s.add_argument("--headroom", type=positive(float), default=0.7,
                   help="share of the measured capacity each replica runs at (default 0.7)")  # fmt: skip
    s.add_argument("--warmup", type=positive(int), default=5, help="sequential requests first (default 5)")
    s.add_argument("--max-in-flight", type=positive(int), default=64, help="connections at most")
    add_frames_args(s)
    s.add_argument("--pin-client", type=cpu_list, metavar="CPUS",
                   help="pin the load generator to these CPUs (1, 1,3, 2-3), e.g. the ones the server "
                        "was not started on with taskset")  # fmt: skip


@dataclass
class Step:
    rate: float  # offered, req/s
    requests: int
    achieved: float
    p50_ms: float | None
    p99_ms: float | None
    errors: dict[str, int]
    passed: bool
    server_cpu_ms: float | None = None  # CPU per request answered; None: the server does not say
    client_cpu_ms: float | None = None


def check(args) -> None:
    """Flags that parse but cannot work, then the server: reachable, ready, serving the model."""
    from loadtest.cli import is_loopback

    if args.headroom > 1:
        raise Refused(f"--headroom is a share of the capacity, at most 1, got {args.headroom:g}")
    if args.min_rate > args.max_rate:
        raise Refused(f"--min-rate {args.min_rate:g} is above --max-rate {args.max_rate:g}")
    args.url = args.url.rstrip("/")
    if not args.url.startswith(("http://", "https://")):
        raise Refused(f"--url must look like http://127.0.0.1:8000, got {args.url!r}")
    if not args.allow_remote and not is_loopback(args.url):
        raise Refused(f"--url {args.url} is not a loopback address; load tests stay on this machine "
                      "unless --allow-remote is given")  # fmt: skip
    try:
        r = httpx.get(f"{args.url}/readyz", timeout=5, trust_env=False)
    except httpx.TransportError as err:
        raise Refused(f"cannot reach {args.url}: {err}") from None
    if r.status_code != 200:
        raise Refused(f"{args.url} is not ready (GET /readyz answered {r.status_code}: {r.text[:200]})")
    served = r.json().get("models", [])
    if args.model not in served:
        raise Refused(f"unknown model {args.model!r}; {args.url} serves {', '.join(served) or 'none'}")


def pin(cpus: set[int] | None) -> str:
    """Pin this process to ``cpus`` (all its threads: the event loop and httpx's); -> for the header."""
    if not hasattr(os, "sched_setaffinity"):
        if cpus is not None:
            raise Refused("--pin-client needs os.sched_setaffinity, which this platform lacks (Linux has it)")
        return "client not pinned"
    allowed = os.sched_getaffinity(0)
    if cpus is None:
        return f"client not pinned (CPUs {cpus_text(allowed)})"
    # the kernel would silently drop CPUs that do not exist so long as one does: refuse instead
    if cpus - allowed:
        raise Refused(f"--pin-client {cpus_text(cpus)}: CPU {cpus_text(cpus - allowed)} does not exist or "
                      f"is not allowed to this process (allowed: {cpus_text(allowed)})")  # fmt: skip
    try:
        os.sched_setaffinity(0, cpus)
    except OSError as err:
        raise Refused(f"--pin-client {cpus_text(cpus)}: {err}") from None
    return f"client pinned to CPU {cpus_text(cpus)} of {cpus_text(allowed)}"


def server_cpu(samples: Samples) -> float | None:
    """The server's CPU seconds so far, None if it does not export them (an older server)."""
    return summed(samples, SERVER_CPU) if any(n == SERVER_CPU for n, _ in samples) else None


def warm_up(url: str, model: str, bodies: Bodies, n: int) -> float:
    """Sequential requests (warm caches and connections); -> their median latency, seconds."""
    took = []
    headers = {"content-type": bodies.content_type}
    with httpx.Client(base_url=url, timeout=60, trust_env=False) as client:
        for i in range(n):
            t0 = time.perf_counter()
            r = client.post(
                f"/plan?model={model}", content=bodies.body(i % len(bodies), "warmup"), headers=headers
            )
            if r.status_code != 200:
                raise Refused(f"warm-up request to {model} answered {r.status_code}: {r.text[:300]}")
            took.append(time.perf_counter() - t0)
    return statistics.median(took)


def step(args, bodies: Bodies, rate: float, n_step: int) -> Step:
    path, headers = f"/plan?model={args.model}", {"content-type": bodies.content_type}

    def make(i: int):
        # request i is vehicle i % V's next keyframe, a new stream per lap and per step
        v, n = i % args.streams, i // args.streams
        k, lap = n % len(bodies), n // len(bodies)
        return path, bodies.body(k, f"capacity-s{n_step}-v{v}-lap{lap}"), headers, k

    if not wait_idle(args.url):  # the last step's backlog would land in this one
        print(f"warning: {args.url} still has /plan requests in flight", file=sys.stderr)
    total = max(1, round(rate * args.step_s))
    server0, client0 = server_cpu(scrape(args.url)), rusage(resource.RUSAGE_SELF)
    with tqdm(total=total, desc=f"{rate:.2f} req/s", unit="req", leave=False, file=sys.stderr) as bar:
        run = run_open_loop(args.url, make, rate, args.step_s, max_requests=total,
                            max_in_flight=args.max_in_flight, drain_s=max(2.0, 3 * args.slo_ms / 1e3),
                            progress=bar.update)  # fmt: skip
    client_s, server1 = rusage(resource.RUSAGE_SELF) - client0, server_cpu(scrape(args.url))
    answered = sum(r[2] > 0 for r in run.rows)
    # a counter that went down is a restarted server: that step's CPU is unknown
    server_s = None if server0 is None or server1 is None or server1 < server0 else server1 - server0

    def per_ms(cpu_s: float | None) -> float | None:
        return cpu_s / answered * 1e3 if cpu_s is not None and answered else None

    s = summarize(run.rows, max(len(run.rows) / rate, run.end - run.start), offered_rps=rate)
    lat = s["latency_ms"] or {}
    p99 = lat.get("p99")
    passed = not s["errors"] and p99 is not None and p99 < args.slo_ms
    return Step(rate, s["requests"], s["achieved_rps"], lat.get("p50"), p99, s["errors"], passed,
                per_ms(server_s), per_ms(client_s))  # fmt: skip


def fmt(v: float | None, digits: int = 1) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


COLUMNS = (("rate req/s", 10), ("requests", 8), ("achieved", 8), ("p50 ms", 7), ("p99 ms", 7),
           ("server CPU ms/req", 17), ("client CPU ms/req", 17))  # fmt: skip
HEADER = "| " + " | ".join(f"{name:>{width}}" for name, width in COLUMNS) + " | errors | verdict |"


def row(s: Step, slo_ms: float) -> str:
    errors = ", ".join(f"{k}: {v}" for k, v in s.errors.items()) or "none"
    verdict = "pass" if s.passed else ("errors" if s.errors else f"p99 >= {slo_ms:g}")
    cells = (
        f"{s.rate:>10.2f} | {s.requests:>8} | {s.achieved:>8.2f} | {fmt(s.p50_ms):>7} | {fmt(s.p99_ms):>7}"
        f" | {fmt(s.server_cpu_ms, 2):>17} | {fmt(s.client_cpu_ms, 2):>17}"
    )
    return f"| {cells} | {errors} | {verdict} |"


def search(args, bodies: Bodies, start: float) -> list[Step]:
    """Double from ``start`` while passing (halve while failing, if the first fails), then bisect."""
    steps: list[Step] = []

    def tried(rate: float) -> Step:
        s = step(args, bodies, rate, len(steps))
        steps.append(s)
        print(row(s, args.slo_ms), flush=True)
        return s

    # rates are kept to 0.01 req/s, so the capacity printed is the rate the fleet arithmetic used
    clamp = lambda r: round(min(args.max_rate, max(args.min_rate, r)), 2)  # noqa: E731
    best = worst = None  # highest pass, lowest failure
    rate = clamp(start)
    while len(steps) < args.max_steps:
        if tried(rate).passed:
            best = rate
            if worst is not None or rate >= args.max_rate:
                break
            rate = clamp(rate * GROWTH)
        else:
            worst = rate
            if best is not None or rate <= args.min_rate:
                break
            rate = clamp(rate / GROWTH)
    bracketed = best is not None and worst is not None
    while bracketed and worst / best > CLOSE_ENOUGH and len(steps) < args.max_steps:
        mid = round((best + worst) / 2, 2)
        if mid in (best, worst):
            break
        if tried(mid).passed:
            best = mid
        else:
            worst = mid
    return steps


def fleet_size(vehicles: int, hz: float, capacity: float, headroom: float) -> int:
    return math.ceil(vehicles * hz / (capacity * headroom))


def main(args) -> int:
    try:
        check(args)
        pinned = pin(args.pin_client)  # before the warm-up: every request comes from the pinned CPUs
        folder = chosen_frames(args)
        bodies = Bodies(load_keyframes(folder))
        one = warm_up(args.url, args.model, bodies, args.warmup)
    except Refused as err:
        print(f"python -m loadtest capacity: error: {err}", file=sys.stderr)
        return 2
    settings = served_settings(args.url) or {}
    shown = ", ".join(f"{k} {settings[k]:g}" for k in SHOWN if k in settings) or "not reported"
    start = args.start_rate or 0.5 / one
    print(f"capacity of {args.model} at {args.url} (settings: {shown}; {pinned}); p99 SLO "
          f"{args.slo_ms:g} ms, no errors; {args.step_s:g} s per rate, at most {args.max_steps} rates; "
          "one request at a time "
          f"took {one * 1e3:.1f} ms (median of {args.warmup}), so the search starts at {start:.2f} req/s",
          flush=True)  # fmt: skip
    print(HEADER + "\n" + "".join(c if c == "|" else "-" for c in HEADER), flush=True)
    try:
        steps = search(args, bodies, start)
    except httpx.TransportError as err:  # the server went away mid-search (wait_idle's scrape)
        print(f"python -m loadtest capacity: error: lost {args.url} mid-search: {err}", file=sys.stderr)
        return 2
    passed = [s for s in steps if s.passed]
    if not passed:
        print(f"no rate tried (down to {min(s.rate for s in steps):.2f} req/s) kept p99 under "
              f"{args.slo_ms:g} ms with no errors: no fleet size", flush=True)  # fmt: skip
        return 1
    capacity = max(s.rate for s in passed)
    failed = [s.rate for s in steps if not s.passed and s.rate > capacity]
    above = f"{min(failed):.2f} req/s failed" if failed else "no higher rate tried: --max-steps or --max-rate"
    print(f"capacity: {capacity:.2f} req/s per replica (the highest rate that passed; {above})")
    at = next(s for s in passed if s.rate == capacity)
    if at.server_cpu_ms is None:
        server = f"- (the server exports no {SERVER_CPU})"
    else:  # CPU seconds per second: near the cores it may use, the server is CPU-bound
        server = f"{at.server_cpu_ms:.2f} ms (busy {at.server_cpu_ms * at.achieved / 1e3:.2f} cores)"
    print(f"CPU per request at {capacity:.2f} req/s: server {server}, client {fmt(at.client_cpu_ms, 2)} ms")
    # floors of other frames would set this CPU against a lighter or heavier decode (docs/service.md)
    profile = f"python -m service.profile --model {args.model} --frames {shlex.quote(str(folder / 'frame0'))}"
    print(f"floors of these frames: {profile}")
    demand, usable = args.vehicles * args.hz, capacity * args.headroom
    replicas = fleet_size(args.vehicles, args.hz, capacity, args.headroom)
    print(f"fleet: {args.vehicles} vehicles x {args.hz:g} Hz = {demand:.2f} req/s; per replica "
          f"{args.headroom:g} x {capacity:.2f} = {usable:.2f} req/s -> {replicas} replicas")  # fmt: skip
    print(f"assuming: every replica is this one (its machine, its settings, the model {args.model}); each "
          f"vehicle sends one frame of {frames_label(args)} every "
          f"{1 / args.hz:g} s; the balancer spreads the load evenly enough that {args.headroom:.0%} of the "
          "capacity covers its unevenness, bursts and a replica draining; the load generator did not "
          "steal the server's CPU (on loopback it shares the machine: then the capacity is a lower "
          "bound)")  # fmt: skip
    return 0
