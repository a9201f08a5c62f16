"""``python -m loadtest overload [--clients 64] [--duration 20s] [--out DIR]``: the service under
more load than it can take, measured against a dima-serve started here for each part.

1. capacity: /plan from one closed-loop client per core (the throughput to keep);
2. overload: ``--clients`` closed-loop clients; every answer's code and latency: the refusals
   (503) should come in milliseconds, the admitted requests should meet their deadline (no 504),
   and good throughput should stay near the capacity;
3. V2 flood: /plan at one client alone, then beside ``--flood`` clients sending batch-64 binary V2
   requests (~23 MB each for Tiny), with the server's peak RSS; then the same flood sent to a
   second dima-serve on the same machine instead (the control: what the flood costs /plan through
   the shared cores alone, whatever the server under test does with it);
4. drain: SIGTERM under load with one upload stalled mid-body: how soon /readyz answers 503, how
   the requests in flight end, and how long until the process exits.
Camera JPEGs (1600x900) as a rig sends them. Writes DIR/overload.json.

``--pin`` separates the server from its load, as a machine where the clients are elsewhere would:
the server under test runs on the first usable core, and everything else (this process's plan
clients, the flood's process, the control's second server) on the other cores. Then the flood's
cost to /plan is what the server under test spends on it, not the flood client's own CPU. Give
the server ``--threads 1`` with it: it has one core.
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing
import os
import signal
import socket
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np

from loadtest.frames import Bodies, camera_frames, load_keyframes
from loadtest.observe import Samples, scrape
from loadtest.server import launch
from loadtest.v2 import binary_request


class Rss:
    """Peak resident memory of a process, sampled every 50 ms in a thread (Linux /proc)."""

    def __init__(self, pid: int):
        self.pid, self.peak_mb, self._stop = pid, 0.0, threading.Event()

    def now_mb(self) -> float:
        with open(f"/proc/{self.pid}/status") as f:
            kb = next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))
        return kb / 1024

    def __enter__(self):
        self.peak_mb = self.now_mb()

        def sample():
            while not self._stop.wait(0.05):
                self.peak_mb = max(self.peak_mb, self.now_mb())

        self._thread = threading.Thread(target=sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


async def closed_loop(url: str, requests, clients: int, duration_s: float) -> list[tuple[float, int, str]]:
    """``clients`` senders back to back for ``duration_s``; ``requests(i)`` -> (path, body,
    headers). -> (latency s, status, reason) per answer (status 0: no connection)."""
    out: list[tuple[float, int, str]] = []
    end = time.monotonic() + duration_s
    limits = httpx.Limits(max_connections=clients, max_keepalive_connections=clients)
    async with httpx.AsyncClient(base_url=url, timeout=60, limits=limits, trust_env=False) as client:

        async def sender(c: int) -> None:
            i = c
            while time.monotonic() < end:
                path, body, headers = requests(i)
                t = time.monotonic()
                try:
                    r = await client.post(path, content=body, headers=headers)
                    reason = r.json().get("reason", "") if r.status_code != 200 else ""
                    out.append((time.monotonic() - t, r.status_code, reason))
                except httpx.TransportError:
                    out.append((time.monotonic() - t, 0, "no_connection"))
                i += clients

        await asyncio.gather(*(sender(c) for c in range(clients)))
    return out


def summary(rows: list[tuple[float, int, str]], duration_s: float) -> dict:
    codes: dict[str, int] = {}
    for _, status, reason in rows:
        key = f"{status} {reason}".strip()
        codes[key] = codes.get(key, 0) + 1

    def pct(status: int) -> dict | None:
        lat = [r[0] * 1e3 for r in rows if r[1] == status]
        if not lat:
            return None
        p50, p99 = np.percentile(lat, [50, 99])
        return {"n": len(lat), "p50_ms": float(p50), "p99_ms": float(p99), "max_ms": float(max(lat))}

    ok = sum(1 for r in rows if r[1] == 200)
    return {"codes": codes, "good_per_s": ok / duration_s, "ok": pct(200), "refused": pct(503)}


def server_durations(before: Samples, after: Samples, code: str) -> dict | None:
    """The server's own /plan request durations of one status code over a run, from its
    histogram's bucket deltas: count, the share within 20 ms, and the bucket holding the p99."""
    name = "dima_request_duration_seconds_bucket"

    def buckets(s: Samples) -> dict[float, float]:
        out: dict[float, float] = {}
        for (n, labels), v in s.items():
            d = dict(labels)
            if n == name and d.get("endpoint") == "/plan" and d.get("code") == code:
                out[float(d["le"])] = out.get(float(d["le"]), 0.0) + v
        return out

    b, a = buckets(before), buckets(after)
    delta = {le: a[le] - b.get(le, 0.0) for le in sorted(a)}
    total = delta.get(float("inf"), 0.0)
    if not total:
        return None
    p99 = next(le for le, n in delta.items() if n >= 0.99 * total)
    return {"n": int(total), "within_20ms": delta.get(0.02, 0.0) / total, "p99_bucket_ms": p99 * 1e3}


def plan_requests(bodies: Bodies, tag: str):
    headers = {"content-type": bodies.content_type}

    def make(i: int):
        return "/plan?model=tiny", bodies.body(i % len(bodies), f"{tag}-{i % 997}"), headers

    return make


def v2_flood_request(url: str, batch: int) -> tuple[str, bytes, dict]:
    """A binary V2 request of ``batch`` random frames for tiny (what a raw-tensor client sends)."""
    rng = np.random.default_rng(0)

    def value(name: str, shape: list[int], dtype) -> np.ndarray:
        if name == "images":
            return rng.integers(0, 256, shape, dtype=np.uint8)
        if name == "command":
            return np.full(shape, 2, np.int64)
        if name == "ego2img":
            return np.tile(np.eye(4, dtype=np.float32), (*shape[:-2], 1, 1))
        return np.zeros(shape, dtype)

    return binary_request(url, "tiny", batch, value, outputs=["trajectory"])


def flood_process(url: str, clients: int, duration_s: float, out, cpus: set[int] | None = None) -> None:
    """``clients`` senders of batch-64 binary V2 requests, back to back (in a process of its own,
    on ``cpus`` if given)."""
    if cpus is not None:
        os.sched_setaffinity(0, cpus)
    req = v2_flood_request(url, 64)
    rows = asyncio.run(closed_loop(url, lambda i: req, clients, duration_s))
    out.put({"codes": summary(rows, duration_s)["codes"], "request_mb": len(req[1]) / 2**20})


def plans_beside_flood(ctx, plan_url: str, flood_url: str, bodies: Bodies, clients: int, duration_s: float,
                       cpus: set[int] | None = None):  # fmt: skip
    """/plan at one client on ``plan_url`` while the flood hits ``flood_url`` from ``cpus``: (plan
    rows, flood's)."""
    codes = ctx.Queue()
    flood = ctx.Process(target=flood_process, args=(flood_url, clients, duration_s + 2, codes, cpus))
    flood.start()
    time.sleep(2)  # the flood under way (and its request built) before the plans start
    plans = asyncio.run(closed_loop(plan_url, plan_requests(bodies, "flood"), 1, duration_s))
    v2 = codes.get(timeout=120)
    flood.join(30)
    return plans, v2


def stalled_upload(url: str) -> socket.socket:
    host, port = url.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)))
    sock.sendall(b"POST /plan HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n"
                 b"Content-Length: 100000\r\n\r\n0123456789")  # fmt: skip
    return sock


async def drain(url: str, proc, bodies: Bodies, clients: int) -> dict:
    """SIGTERM while ``clients`` send /plan and one upload stalls; when /readyz says 503."""
    sock = stalled_upload(url)
    load = asyncio.create_task(closed_loop(url, plan_requests(bodies, "drain"), clients, 4.0))
    await asyncio.sleep(2.0)
    async with httpx.AsyncClient(base_url=url, timeout=5, trust_env=False) as probe:
        loaded = []  # /readyz's own latency under this load, before the signal
        for _ in range(20):
            t = time.monotonic()
            await probe.get("/readyz")
            loaded.append(time.monotonic() - t)
            await asyncio.sleep(0.02)
        t0 = time.monotonic()
        os.kill(proc.pid, signal.SIGTERM)
        not_ready_s = None
        while time.monotonic() - t0 < 10:
            try:
                if (await probe.get("/readyz")).status_code == 503:
                    not_ready_s = time.monotonic() - t0
                    break
            except httpx.TransportError:
                not_ready_s = time.monotonic() - t0  # closed: not ready either
                break
    rows = await load
    exit_s = None
    while time.monotonic() - t0 < 120:
        if proc.poll() is not None:
            exit_s = time.monotonic() - t0
            break
        await asyncio.sleep(0.01)
    sock.close()
    return {"readyz_503_ms": None if not_ready_s is None else not_ready_s * 1e3,
            "readyz_before_p50_ms": float(np.median(loaded)) * 1e3, "readyz_before_max_ms": max(loaded) * 1e3,
            "exit_s": exit_s, "requests": summary(rows, 4.0)["codes"]}  # fmt: skip


def add_parser(sub) -> None:
    o = sub.add_parser("overload", help="64 clients, a V2 flood and a SIGTERM: the hardening bars",
                       description=__doc__)  # fmt: skip
    o.add_argument("--clients", type=int, default=64)
    o.add_argument("--flood", type=int, default=16, help="V2 clients sending batch-64 requests")
    o.add_argument("--duration", type=float, default=20.0, help="seconds per measured run")
    o.add_argument("--threads", type=int, default=2, help="ONNX Runtime threads of the service")
    o.add_argument("--model-dir", type=Path, default=Path("artifacts"))
    o.add_argument("--out", type=Path, default=Path("runs/overload"))
    o.add_argument("--parts", type=lambda t: set(t.split(",")), default={"overload", "flood", "drain"},
                   help="comma-separated: overload (with the capacity run), flood, drain")  # fmt: skip
    o.add_argument("--pin", action="store_true",
                   help="the server on the first usable core; clients and flood on the rest")  # fmt: skip


def split_cores(pin: bool) -> tuple[set[int] | None, set[int] | None]:
    """(the server's cores, everyone else's): the first usable core and the rest with ``pin``
    (which needs two), else (None, None): unpinned."""
    if not pin:
        return None, None
    usable = sorted(os.sched_getaffinity(0))
    if len(usable) < 2:
        raise ValueError(f"--pin needs two usable cores, this process has {len(usable)}")
    return {usable[0]}, set(usable[1:])


def main(args) -> int:
    bodies = Bodies(load_keyframes(camera_frames("val", 0)))
    result: dict = {"clients": args.clients, "flood": args.flood, "duration_s": args.duration}
    try:
        server_cpus, load_cpus = split_cores(args.pin)
    except ValueError as err:
        print(f"python -m loadtest overload: error: {err}", file=sys.stderr)
        return 2
    if args.pin:
        result["pinned"] = {"server": sorted(server_cpus), "load": sorted(load_cpus)}
        # this process's clients, and what it spawns, stay off the server's core
        os.sched_setaffinity(0, load_cpus)
    proc, url = launch(args.model_dir, ["tiny"], args.threads, cpus=server_cpus)
    try:
        d = args.duration
        warm = asyncio.run(closed_loop(url, plan_requests(bodies, "warm"), 2, 3.0))
        if not any(r[1] == 200 for r in warm):
            raise RuntimeError(f"the warm-up got no plan: {warm[:3]}")
        runs = (("capacity", os.cpu_count() or 2), ("overload", args.clients), ("one", 1))
        for name, clients in (r for r in runs if r[0] == "one" or "overload" in args.parts):
            before = scrape(url)
            rows = asyncio.run(closed_loop(url, plan_requests(bodies, name), clients, d))
            after = scrape(url)
            server = {c: server_durations(before, after, c) for c in ("200", "503")}
            result[name] = summary(rows, d) | {"clients": clients, "server": server}
            print(f"{name} ({clients} clients): {json.dumps(result[name])}", flush=True)
        if "flood" in args.parts:
            # the flood runs in its own process: sharing the plan client's event loop, its 23 MB
            # uploads would delay the plan client's own requests and read as a slow server
            ctx = multiprocessing.get_context("spawn")
            with Rss(proc.pid) as rss:
                base_mb = rss.now_mb()
                plans, v2 = plans_beside_flood(ctx, url, url, bodies, args.flood, d, load_cpus)
            result["v2_flood"] = {"plan": summary(plans, d), "v2": v2["codes"], "rss_before_mb": base_mb,
                                  "rss_peak_mb": rss.peak_mb, "request_mb": v2["request_mb"]}  # fmt: skip
            other, other_url = launch(args.model_dir, ["tiny"], args.threads, cpus=load_cpus)
            try:
                plans, v2 = plans_beside_flood(ctx, url, other_url, bodies, args.flood, d, load_cpus)
            finally:
                other.terminate()
                other.wait(30)
            result["v2_flood_elsewhere"] = {"plan": summary(plans, d), "v2": v2["codes"]}
            for key in ("v2_flood", "v2_flood_elsewhere"):
                share = result[key]["plan"]["good_per_s"] / max(1e-9, result["one"]["good_per_s"])
                result[key]["plan_share_of_alone"] = share
                print(f"{key.replace('_', ' ')}: {json.dumps(result[key])}", flush=True)
    finally:
        proc.terminate()
        proc.wait(30)
    if "drain" not in args.parts:
        return _write(args, result)
    proc, url = launch(
        args.model_dir, ["tiny"], args.threads, extra=["--drain_grace_s", "5"], cpus=server_cpus
    )
    try:
        result["drain"] = asyncio.run(drain(url, proc, bodies, 8)) | {"grace_s": 5}
        print(f"drain: {json.dumps(result['drain'])}", flush=True)
    finally:
        if proc.poll() is None:
            proc.kill()
    return _write(args, result)


def _write(args, result: dict) -> int:
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "overload.json").write_text(json.dumps(result, indent=1))
    print(f"wrote {args.out / 'overload.json'}")
    return 0
