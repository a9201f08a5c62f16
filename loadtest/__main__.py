"""``python -m loadtest compare --models tiny,base --out DIR [--users 1,2,4,8] [--duration 30s]
[--rate R] [--url URL] [--frames camera|model] [--smoke] [--ask]``

``--models`` names targets (``loadtest.targets``): ``NAME`` is a model's vision planner,
``NAME:dual`` the same model in ``/plan``'s dual mode. Starts dima-serve with the models
(unless ``--url``), warms each target up, then per target: a
closed-loop sweep with Locust (N vehicles sending back to back, N from ``--users``) and an
open-loop run at a constant arrival rate (default 70 % of the best closed-loop throughput, so
the server is loaded but not overloaded). The runs never overlap: each waits until the server
has nothing in flight, and ``/metrics`` is scraped around each one. Writes DIR/report.md,
latency.png, timeline.png, results.json and requests.csv. With ``--ask`` the server also serves
the MLLM, and ``loadtest ask``'s runs follow (/ask alone, /plan alone, both): ask.md, ask.json
and ask.png, and their tables at the end of report.md.
"""

from __future__ import annotations

import argparse
import collections
import secrets
import shlex
import subprocess
import sys
import threading
from datetime import UTC, datetime
from functools import partial

import httpx
from tqdm import tqdm

from loadtest import ask, capacity, cli, fleet, fuzz, overload, report, soak
from loadtest.closedloop import run_locust
from loadtest.frames import Bodies, chosen_frames, load_keyframes, model_frames
from loadtest.observe import CpuMeter, breakdown, machine, scrape, wait_idle
from loadtest.openloop import run_open_loop
from loadtest.server import launch, served_settings
from loadtest.stats import summarize
from loadtest.targets import Mode, Target, served

OPEN_LOOP_SHARE = 0.7


class Refused(Exception):
    """Input the comparison cannot run with; the message is for the user."""


def _get(url: str, path: str) -> httpx.Response:
    try:
        return httpx.get(f"{url}{path}", timeout=5, trust_env=False)
    except httpx.TransportError as err:
        raise Refused(f"cannot reach {url}: {err}") from None


def _check_models(args) -> None:
    dual = [t.model for t in args.models if t.mode is Mode.DUAL]
    without: list[str] = []
    if args.url:
        r = _get(args.url, "/readyz")
        if r.status_code != 200:
            raise Refused(f"{args.url} is not ready (GET /readyz answered {r.status_code})")
        loaded = set(r.json().get("models", []))
        missing = [m for m in served(args.models) if m not in loaded]
        where = f"loaded at {args.url}: {', '.join(sorted(loaded)) or 'none'}"
        if not missing and dual:
            cards = {c["id"]: c for c in _get(args.url, "/v1/models").json()["data"]}
            without = [m for m in dual if not cards.get(m, {}).get("dual")]
    else:
        missing = [m for m in served(args.models) if not (args.model_dir / m / "planner.onnx").is_file()]
        where = f"no planner.onnx under {args.model_dir} (run python -m export)"
        without = [m for m in dual if not (args.model_dir / m / "dual.onnx").is_file()]
    if missing:
        raise Refused(f"unknown model(s) {', '.join(missing)}; {where}")
    if without:
        raise Refused(f"{', '.join(without)} cannot plan in dual mode: no dual.onnx (python -m export.dual)")


class Service:
    """dima-serve in a subprocess (``loadtest.server.launch``), its stderr drained in a thread:
    a full pipe would otherwise block the server mid-run."""

    def __init__(self, args):
        extra = ["--ask", "true", "--ask_model", args.ask_model] if args.ask else []
        try:
            self.proc, self.url = launch(args.model_dir, served(args.models), args.threads, extra=extra)
        except RuntimeError as err:
            raise Refused(f"could not start dima-serve: {err}") from None
        self.settings = served_settings(self.url)
        self.tail = collections.deque(maxlen=40)
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        for line in self.proc.stderr:
            self.tail.append(line)

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _warm_up(url: str, target: Target, bodies: Bodies, n: int) -> None:
    """Sequential requests so the first measured ones meet warm caches and connections."""
    stream = f"warmup-{secrets.token_hex(3)}"
    with httpx.Client(base_url=url, timeout=60, trust_env=False) as client:
        for i in range(n):
            r = client.post(
                target.path,
                content=bodies.body(i % len(bodies), stream),
                headers={"content-type": bodies.content_type},
            )
            if r.status_code != 200:
                raise Refused(f"warm-up request to {target.label} answered {r.status_code}: {r.text[:300]}")


def _line(model: str, label: str, s: dict) -> str:
    lat = s["latency_ms"] or {}
    errors = ", ".join(f"{k}: {v}" for k, v in s["errors"].items()) or "none"
    f, cpu = report.fmt, s["cpu"]
    return (
        f"[{model}] {label}: {s['fps']:.2f} FPS, p50 {f(lat.get('p50'))} ms, p99 {f(lat.get('p99'))} ms, "
        f"errors {errors}, client CPU {f(cpu['client_cpu_pct'], 0)} %, "
        f"server CPU {f(cpu['server_cpu_pct'], 0)} %"
    )


def _measure(url: str, target: Target, meter: CpuMeter, go) -> tuple:
    """Run ``go()`` between two scrapes of /metrics, once the server is idle;
    -> (run, server breakdown, cpu)."""
    if not wait_idle(url):
        print(f"warning: {url} still has /plan requests in flight; this run overlaps them", file=sys.stderr)
    before = scrape(url)
    with meter:
        run = go()
    wait_idle(url)
    return run, breakdown(before, scrape(url), target.model, target.mode), meter.result


def _closed(args, url: str, pid: int | None, target: Target, folder, users: int) -> tuple[dict, list]:
    name = target.label
    run_id = f"{secrets.token_hex(3)}-{target.slug}-u{users}"
    go = partial(run_locust, url, target, users, args.duration, folder, args.out / "locust", run_id)
    run, server, cpu = _measure(url, target, CpuMeter("children", pid), go)
    if run.cpu_s is not None:  # Locust's CPU over the run itself, its start-up left out
        cpu |= {"client_cpu_pct_with_startup": cpu["client_cpu_pct"]}
        cpu["client_cpu_pct"] = 100 * run.cpu_s / max(run.end - run.start, 1e-9)
    s = summarize(run.rows, run.end - run.start)
    s |= {"kind": "closed", "users": users, "start": run.start, "end": run.end, "server": server, "cpu": cpu}
    s |= {"locust": run.locust, "client_saturated": run.client_saturated}
    print(_line(name, report.run_label(s), s), flush=True)
    return s, run.rows


def _open(args, url: str, pid: int | None, target: Target, bodies: Bodies, rate: float) -> tuple[dict, list]:
    name, run_id = target.label, f"{secrets.token_hex(3)}-{target.slug}-open"
    path, headers = target.path, {"content-type": bodies.content_type}

    def make(i: int):
        # request i belongs to vehicle i % V, which sends its keyframes in order, a new stream per lap
        v, n = i % args.vehicles, i // args.vehicles
        k, lap = n % len(bodies), n // len(bodies)
        return path, bodies.body(k, f"{run_id}-o{v}-lap{lap}"), headers, k

    total = min(args.max_requests, max(1, round(rate * args.open_duration)))
    with tqdm(total=total, desc=f"{name} open loop {rate:.2f} req/s", unit="req", leave=False) as bar:
        go = partial(run_open_loop, url, make, rate, args.open_duration, max_requests=args.max_requests,
                     max_in_flight=args.max_in_flight, progress=bar.update)  # fmt: skip
        run, server, cpu = _measure(url, target, CpuMeter("self", pid), go)
    # the window is at least the scheduled span: n requests at `rate` take n / rate, even though
    # the last one is due 1 / rate before that
    s = summarize(run.rows, max(len(run.rows) / rate, run.end - run.start), offered_rps=rate)
    s |= {"kind": "open", "users": None, "vehicles": args.vehicles, "start": run.start, "end": run.end}
    s |= {"server": server, "cpu": cpu}
    print(_line(name, report.run_label(s), s), flush=True)
    return s, run.rows


def _bench_model(args, url: str, pid: int | None, target: Target, folder, samples: dict) -> list[dict]:
    bodies = Bodies(load_keyframes(folder))
    _warm_up(url, target, bodies, args.warmup)
    runs = []
    for users in args.users:
        runs.append(_closed(args, url, pid, target, folder, users))
    rate = args.rate or OPEN_LOOP_SHARE * max(s["fps"] for s, _ in runs)
    if rate > 0:
        runs.append(_open(args, url, pid, target, bodies, rate))
    else:
        print(f"[{target.label}] no successful closed-loop plan: open loop skipped", flush=True)
    for s, rows in runs:
        samples[target.label, report.run_label(s)] = rows
    return [s for s, _ in runs]


def _frames_desc(args, folder, bodies_bytes: int) -> str:
    kind = "camera JPEGs" if args.frames == "camera" else "model-size PNGs"
    if args.frames_dir is not None:
        return f"{args.frames} ({kind}, ~{bodies_bytes / 1e6:.2f} MB per request), from {args.frames_dir}"
    return (
        f"{args.frames} ({kind}, ~{bodies_bytes / 1e6:.2f} MB per request), {args.split} scene {args.scene}, "
        f"from camera renders at {args.frame_size[0]}x{args.frame_size[1]}, cached in {folder}"
    )


def _ask_runs(args, url: str, cameras, command: str) -> tuple:
    """``loadtest ask``'s three runs on this server (it serves the MLLM: ``--ask``)."""
    if Target("tiny") not in args.models:
        raise Refused("--ask measures /plan of tiny beside /ask: include tiny in --models")
    runs = argparse.Namespace(duration=args.open_duration, ask_rate=args.ask_rate, vehicles=args.vehicles,
                              plan_rate=args.ask_plan_rate, tokens=args.ask_tokens)  # fmt: skip
    if why := ask.check(runs):
        raise Refused(why)
    return ask.measure(url, Bodies(load_keyframes(cameras)), runs, command)


def compare(args, argv: list[str]) -> int:
    _check_models(args)
    if args.frames_dir is None:
        print(f"frames: {args.split} scene {args.scene} at {args.frame_size[0]}x{args.frame_size[1]} "
              "(rendered once, then cached)", flush=True)  # fmt: skip
    cameras = chosen_frames(args, args.split, args.scene)
    levels = len(args.users) * (args.duration + 2) + args.open_duration + 2
    print(
        f"plan: {len(args.models)} model(s) x ({len(args.users)} closed-loop levels x {args.duration:g} s + "
        f"open loop {args.open_duration:g} s), about {len(args.models) * levels / 60:.1f} min",
        flush=True,
    )
    service = None if args.url else Service(args)
    url = args.url or service.url
    results = {
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "command": "python -m loadtest " + shlex.join(argv),
        "machine": machine(),
        "server": {"url": url, "settings": service.settings if service else None},
        "models": {},
    }
    samples: dict = {}
    try:
        cards = {c["id"]: c for c in _get(url, "/v1/models").json()["data"]}
        for target in args.models:
            card = cards[target.model]
            folder = cameras if args.frames == "camera" else model_frames(cameras, tuple(card["image_size"]))
            size = len(Bodies(load_keyframes(folder)).body(0, "x"))
            results["models"][target.label] = {
                "model": target.model,
                "mode": str(target.mode),
                "card": {k: card[k] for k in ("version", "image_size", "temporal", "uses_ego_status")},
                "frames": _frames_desc(args, folder, size),
                "runs": [],
            }
            pid = service.proc.pid if service else None
            results["models"][target.label]["runs"] = _bench_model(args, url, pid, target, folder, samples)
        if args.ask:
            asked = _ask_runs(args, url, cameras, results["command"])
    except BaseException:
        if service and service.tail:
            print("dima-serve stderr (last lines):\n" + "".join(service.tail), file=sys.stderr)
        raise
    finally:
        if service:
            service.stop()
    first = next(iter(results["models"].values()))
    results["args"] = {
        "models": [t.label for t in args.models],
        "users": args.users,
        "duration_s": args.duration,
        "open_duration_s": args.open_duration,
        "rate": args.rate,
        "vehicles": args.vehicles,
        "max_in_flight": args.max_in_flight,
        "max_requests": args.max_requests,
        "warmup": args.warmup,
        "frames": args.frames,
        "frames_desc": first["frames"],
        "frame_size": list(args.frame_size),
        "smoke": args.smoke,
        "url_given": bool(args.url),
    }
    report.write_all(args.out, results, samples)
    print(f"wrote {args.out}/report.md, latency.png, timeline.png, results.json, requests.csv")
    if args.ask:
        ask.write(args.out, *asked)
        with open(args.out / "report.md", "a") as f:
            f.write("\n" + ask.report(asked[0]).replace("# /ask", "## /ask", 1))
        print(f"wrote {args.out}/ask.md, ask.json, ask.png (and the /ask section of report.md)")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = cli.parse(argv)  # bad flags: argparse prints why and exits 2
    try:
        if args.cmd == "fuzz":
            return fuzz.main(args)
        if args.cmd == "overload":
            return overload.main(args)
        if args.cmd == "soak":
            return soak.main(args)
        if args.cmd == "ask":
            return ask.main(args)
        if args.cmd == "capacity":
            return capacity.main(args)
        if args.cmd == "fleet":
            return fleet.main(args)
        return compare(args, argv)
    except Refused as err:
        print(f"python -m loadtest: error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
