"""Where one ``/plan`` request's CPU goes: ``python -m service.profile [--model_dir artifacts]
[--model tiny] [--runs 200] [--threads 2] [--ort-spin run] [--decode-threads 2] [--spy-rate 200]
[--clients 1] [--frames DIR] [--json out.json]``.

Three measurements, one after the other (on two cores they would skew each other):
1. each stage's floor alone, in this process (``service.floors``): wall p50 and CPU per call;
2. a bare ASGI echo of the same body under uvicorn: the HTTP floor, client p50 and server CPU;
3. a real ``dima-serve`` answering the same ``/plan`` body from one sequential client, twice:
   unsampled, for the latency bars, then sampled by ``py-spy --threads`` (a sampling profiler
   that reads the process from outside, so the server runs unmodified; its own CPU on the other
   core still slows the server, which is why the bars do not use that run). Each thread's CPU
   over the sampled run is read exactly from ``/proc`` and split over the stages in proportion to
   that thread's samples (``service.sampling``: a sample is charged to the innermost stage its
   stack is in; a thread the sampler never sees has no Python frames: ONNX Runtime's pool). With
   ``--clients K`` the sampled run has K clients whose requests overlap: the server saturated,
   each stage's CPU under load beside the same floors;
   the unsampled run also times the JPEG and ORT floors after each request (the third of three
   calls back to back, so warm), while the server idles, so that the bars compare request and
   floors on the same host minute (this shared host's speed drifts by half within minutes).
The table sets each stage's CPU in the server beside its floor, then the CPU by thread and the
frames that take the most; the last lines check issue 19's latency bars against the floors of the
same run. py-spy needs ptrace (the server's user, or CAP_SYS_PTRACE in a container).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from model.world.camera import CAMERAS
from service import floors
from service.bench import EXAMPLE, camera_frames, decoded, free_port, start_server
from service.models import ServedModel, Spin
from service.sampling import NATIVE, OTHER, RULES, charge, cpu_s, read_raw, thread_cpu
from service.schemas import PlanMeta, PlanResponse


def floor(fn, runs: int, warmup: int = 3) -> dict:
    """Wall p50 (ms) and CPU per call (ms, every thread of this process) of ``fn``."""
    c = time.process_time()
    times = floors.timed(fn, runs, warmup)
    cpu = (time.process_time() - c) / (runs + warmup)  # the CPU clock saw the warm-up calls too
    return {"wall_ms": float(np.median(times) * 1e3), "cpu_ms": cpu * 1e3}


def _post(client, path: str, body: bytes) -> dict:
    r = client.post(path, content=body)
    if r.status_code != 200:
        raise RuntimeError(f"{path} answered {r.status_code}: {r.text[:300]}")
    return r.json()


def _figures(times: list[float], timing: list[dict], runs: int, cpu_s_used: float, before: dict, after: dict
             ) -> dict:  # fmt: skip
    """Client p50 ms, server CPU ms per request (all of it and by thread id), the server's timing
    medians when it sends them."""
    per_thread = {tid: (v - before.get(tid, 0.0)) / runs * 1e3 for tid, v in after.items()}
    med = {k: float(np.median([t[k] for t in timing])) for k in timing[0]} if timing else None
    return {"p50_ms": float(np.median(times) * 1e3), "cpu_ms": cpu_s_used / runs * 1e3, "server_ms": med,
            "thread_cpu_ms": per_thread}  # fmt: skip


def post_loop(url: str, path: str, body: bytes, ctype: str, runs: int, pid: int, label: str,
              between: dict[str, Callable[[], object]] | None = None) -> dict:  # fmt: skip
    """One client posting ``body`` ``runs`` times in sequence: ``_figures``. ``between``: floors
    run after each request while the server idles, so that they meet the same host as the requests
    (this shared host's speed drifts within a minute); each is run three times back to back and the
    third is timed, so it is warm as a floor is; their p50 ms come back as ``between_ms``."""
    import httpx

    between = between or {}
    times, timing, paired = [], [], {name: [] for name in between}
    with httpx.Client(base_url=url, timeout=30, headers={"content-type": ctype}) as client:
        for _ in range(5):  # warm the connection and the caches
            _post(client, path, body)
        c, before = cpu_s(pid), thread_cpu(pid)
        for _ in tqdm(range(runs), desc=label, unit="req", leave=False):
            t = time.perf_counter()
            js = _post(client, path, body)
            times.append(time.perf_counter() - t)
            if "timing" in js:
                timing.append(js["timing"])
            for name, fn in between.items():
                fn(), fn()
                t = time.perf_counter()
                fn()
                paired[name].append(time.perf_counter() - t)
        cpu = cpu_s(pid) - c
        after = thread_cpu(pid)
    return _figures(times, timing, runs, cpu, before, after) | {
        "between_ms": {k: float(np.median(v) * 1e3) for k, v in paired.items()}
    }


def echo_floor(body: bytes, ctype: str, runs: int) -> dict:
    port = free_port()
    cmd = [sys.executable, "-m", "uvicorn", "service.floors:echo", "--port", str(port),
           "--log-level", "warning", "--no-access-log"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    import httpx

    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(200):
            try:
                httpx.post(url, content=b"", timeout=1)
                break
            except httpx.TransportError:
                time.sleep(0.1)
        return post_loop(url, "/", body, ctype, runs, proc.pid, "ASGI echo")
    finally:
        proc.terminate()
        proc.wait(10)


def load_loop(url: str, path: str, body: bytes, ctype: str, runs: int, pid: int, clients: int) -> dict:
    """``clients`` clients (threads, a connection each) posting ``body`` back to back, ``runs``
    requests between them: the server saturated, its requests overlapping. ``_figures``, the
    rate the server kept up and the mean batch it ran."""
    import httpx

    start = threading.Barrier(clients + 1)  # the CPU is read once every connection is warm

    def client(n: int) -> list[tuple[float, dict]]:
        with httpx.Client(base_url=url, timeout=30, headers={"content-type": ctype}) as http:
            try:
                _post(http, path, body)  # its connection, warm
            finally:  # a client that failed still arrives: the others are not left waiting
                start.wait()
            answered = []
            for _ in range(n):
                t = time.perf_counter()
                js = _post(http, path, body)
                answered.append((time.perf_counter() - t, js))
            return answered

    shares = [runs // clients + (i < runs % clients) for i in range(clients)]
    with ThreadPoolExecutor(clients) as pool:
        done = [pool.submit(client, n) for n in shares]
        start.wait()
        c, before, t0 = cpu_s(pid), thread_cpu(pid), time.perf_counter()
        answered = [a for f in done for a in f.result()]
        wall, cpu, after = time.perf_counter() - t0, cpu_s(pid) - c, thread_cpu(pid)
    times, replies = [t for t, _ in answered], [js for _, js in answered]
    return _figures(times, [js["timing"] for js in replies], runs, cpu, before, after) | {
        "rate": runs / wall,
        "mean_batch": float(np.mean([js["batch_size"] for js in replies])),
    }


def spied(url: str, pid: int, body: bytes, ctype: str, model: str, runs: int, rate: int,
          clients: int = 1) -> dict:  # fmt: skip
    """``post_loop`` (or ``load_loop`` for more than one client) against dima-serve with py-spy
    sampling it: adds CPU ms per request by stage, by thread role, and the innermost frames that
    take the most."""
    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "raw.txt"
        cmd = [spy, "record", "--pid", str(pid), "--rate", str(rate), "--format", "raw", "--threads",
               "--nonblocking", "--output", str(raw)]  # fmt: skip
        sampler = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        time.sleep(1.0)  # py-spy attaches
        if sampler.poll() is not None:
            raise RuntimeError(f"py-spy could not sample the server: {sampler.stderr.read()[-500:]}")
        try:
            path = f"/plan?model={model}"
            if clients > 1:
                out = load_loop(url, path, body, ctype, runs, pid, clients)
            else:
                out = post_loop(url, path, body, ctype, runs, pid, f"/plan {model}")
        finally:
            sampler.send_signal(signal.SIGINT)  # py-spy writes what it has on Ctrl-C
            sampler.wait(30)
        sampled = read_raw(raw.read_text()) if raw.is_file() else {}
    return out | charge(out.pop("thread_cpu_ms"), sampled)


def response_floor(model: ServedModel, item, meta: PlanMeta) -> Callable[[], bytes]:
    out = model.run([item])[0]
    times = model.waypoint_times

    def build() -> bytes:
        return PlanResponse(
            request_id="0" * 32, model=model.name, version=model.version, mode="vision", command=meta.command,
            waypoints=[{"t": t, "x": float(x), "y": float(y)} for t, (x, y) in zip(times, out["trajectory"],
                                                                                     strict=True)],
            previous_frame="no_stream", used_previous_frame=False, batch_size=1,
            timing={"decode_ms": 1.0, "queue_ms": 1.0, "inference_ms": 1.0, "total_ms": 1.0},
        ).model_dump_json(exclude_none=True).encode()  # fmt: skip

    return build


def measure_floors(model: ServedModel, frames: dict[str, bytes], body: bytes, ctype: str, meta: PlanMeta,
                   runs: int) -> tuple[dict, dict, float]:  # fmt: skip
    """The floors by stage, the server's own decode path alone (header checks, decode, resize),
    and ORT's p50 ms in the server's rhythm (``ort_in_rhythm``)."""
    size, jpegs = model.image_size, [frames[c] for c in CAMERAS]
    item = decoded(model, frames, meta)
    feed = model.feed([item])
    scaled = floors.jpeg_scaled(jpegs, size)
    floor_of = {
        "multipart": floor(floors.multipart_parser(body, ctype), runs),
        "decode (JPEG)": floor(lambda: floors.jpeg_scaled(jpegs, size), runs),
        "resize": floor(floors.resize_only(scaled, size), runs),
        "feed": floor(lambda: model.feed([item]), runs),
        "inference (ORT)": floor(lambda: model.session.run(None, feed), runs),
        "response (build, JSON)": floor(response_floor(model, item, meta), runs),
    }
    server_decode = floor(lambda: floors.server_decode(jpegs, size), runs)
    return floor_of, server_decode, ort_in_rhythm(model, feed, jpegs, runs)


def ort_in_rhythm(model: ServedModel, feed: dict, jpegs: list[bytes], runs: int) -> float:
    """p50 ms of ``session.run`` in the server's rhythm: each run in its own thread right after
    the six cameras were decoded in another, as one sequential client makes the server do. Set
    beside ORT alone (back to back), it shows what an idle gap costs the intra-op pool."""
    from concurrent.futures import ThreadPoolExecutor

    times = []
    with ThreadPoolExecutor(1) as decode, ThreadPoolExecutor(1) as infer:
        for i in range(runs + 3):
            decode.submit(floors.server_decode, jpegs, model.image_size).result()
            t = time.perf_counter()
            infer.submit(model.session.run, None, feed).result()
            if i >= 3:
                times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e3)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m service.profile", description=__doc__.split("\n")[0])
    p.add_argument("--model_dir", type=Path, default=Path("artifacts"))
    p.add_argument("--model", default="tiny")
    p.add_argument("--runs", type=int, default=200)
    p.add_argument("--threads", type=int, default=2, help="ONNX Runtime threads, alone and in the server")
    p.add_argument("--spy-rate", type=int, default=200, help="py-spy samples a second")
    p.add_argument(
        "--ort-spin",
        choices=[s.value for s in Spin],
        default=Spin.RUN.value,
        help="when ONNX Runtime's threads busy-wait (service.models.Spin), alone and in the server",
    )
    p.add_argument("--decode-threads", type=int, default=2, help="the server's decode pool")
    p.add_argument("--clients", type=int, default=1,
                   help="clients in the sampled run: above 1 they overlap, and the stage table is the "
                   "server's CPU under saturating load (the bars still come from one client)")  # fmt: skip
    frames_help = (
        "a keyframe folder: six camera JPEGs and a meta.json (default examples/frame0); a load "
        "test's own (its frame cache's frame0) sets its CPU per request beside these floors"
    )
    p.add_argument("--frames", type=Path, default=EXAMPLE, help=frames_help)
    p.add_argument("--json", type=Path, help="write the figures here too")
    args = p.parse_args(argv)
    if not (args.model_dir / args.model / "planner.onnx").is_file():
        print(f"no planner.onnx for {args.model} under {args.model_dir} (run python -m export)",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        meta_json = (args.frames / "meta.json").read_text()
        frames = camera_frames(args.frames)
    except OSError as err:
        print(f"--frames {args.frames}: {err.strerror}: {err.filename} (six camera JPEGs and a meta.json)",
              file=sys.stderr)  # fmt: skip
        return 2
    meta = PlanMeta(**{k: v for k, v in json.loads(meta_json).items() if k in ("command", "ego_status")})
    body, ctype = floors.multipart_body(frames, meta.model_dump_json(exclude_none=True))

    model = ServedModel(args.model_dir / args.model, args.threads, spin=Spin(args.ort_spin))
    floor_of, server_decode, rhythm_ms = measure_floors(model, frames, body, ctype, meta, args.runs)
    echo = echo_floor(body, ctype, args.runs)
    floor_of["HTTP + framework"] = {"wall_ms": echo["p50_ms"], "cpu_ms": echo["cpu_ms"]}

    flags = ("--ort_spin", args.ort_spin, "--decode_threads", str(args.decode_threads))
    proc, url = start_server(args.model_dir, [args.model], args.threads, flags)
    try:
        path, jpegs = f"/plan?model={args.model}", [frames[c] for c in CAMERAS]
        feed = model.feed([decoded(model, frames, meta)])
        paired = {"decode (JPEG)": lambda: floors.jpeg_scaled(jpegs, model.image_size),
                  "inference (ORT)": lambda: model.session.run(None, feed)}  # fmt: skip
        plain = post_loop(url, path, body, ctype, args.runs, proc.pid, "/plan, floors between", paired)
        plain.pop("thread_cpu_ms")
        served = spied(url, proc.pid, body, ctype, args.model, args.runs, args.spy_rate, args.clients)
    finally:
        proc.terminate()
        proc.wait(10)
    report(args, floor_of, server_decode, rhythm_ms, echo, served, plain)
    if args.json:
        args.json.write_text(json.dumps({"model": args.model, "threads": args.threads, "runs": args.runs,
                                         "floors": floor_of, "server_decode": server_decode,
                                         "ort_in_rhythm_ms": rhythm_ms, "echo": echo, "plain": plain,
                                         "served": served}, indent=1))  # fmt: skip
    return 0


def report(args, floor_of: dict, server_decode: dict, rhythm_ms: float, echo: dict, served: dict,
           plain: dict) -> None:  # fmt: skip
    stages = served["stages_ms"]
    load = "" if args.clients == 1 else (f": under load, {served['rate']:.1f} requests/s, mean batch "
                                         f"{served['mean_batch']:.2f}")  # fmt: skip
    print(f"{os.cpu_count()} CPUs, {args.model}, ONNX Runtime {args.threads} threads, {args.runs} requests, "
          f"(spin {args.ort_spin}), {args.decode_threads} decode threads, six 1600x900 JPEGs; py-spy at "
          f"{args.spy_rate} Hz, {args.clients} client(s){load}")  # fmt: skip
    print("| stage | server CPU ms/request | floor alone: CPU ms (wall p50 ms) |")
    print("|---|---:|---:|")
    order = [s for s, _ in RULES] + [OTHER, NATIVE]
    for stage in order:
        f = floor_of.get(stage)
        alone = "-" if f is None else f"{f['cpu_ms']:.2f} ({f['wall_ms']:.2f})"
        print(f"| {stage} | {stages.get(stage, 0.0):.2f} | {alone} |")
    total_floor = sum(f["cpu_ms"] for f in floor_of.values())
    print(f"| **all** | **{served['cpu_ms']:.2f}** | **{total_floor:.2f}** |")
    s, u = served["server_ms"], plain["server_ms"]
    print(f"\n/plan p50 {plain['p50_ms']:.1f} ms unsampled (server: decode {u['decode_ms']:.1f}, queue "
          f"{u['queue_ms']:.1f}, inference {u['inference_ms']:.1f}), {plain['cpu_ms']:.1f} ms CPU a request; "
          f"under py-spy {served['p50_ms']:.1f} ms (inference {s['inference_ms']:.1f}); bare ASGI echo p50 "
          f"{echo['p50_ms']:.1f} ms")  # fmt: skip
    print(f"server CPU per request {served['cpu_ms']:.1f} ms = {served['cpu_ms'] / total_floor:.2f}x the sum "
          f"of the floors ({total_floor:.1f} ms)")  # fmt: skip
    roles = sorted(served["threads_ms"].items(), key=lambda kv: -kv[1])
    print("\nCPU ms per request by thread: " + ", ".join(f"{k} {v:.1f}" for k, v in roles))
    print("where the time goes (innermost frames, CPU ms per request):")
    for t in served["top_frames"]:
        print(f"  {t['ms']:6.2f}  {t['stage']:<24} {t['frame']}")
    print("the event loop's own (MainThread):")
    for t in served["thread_frames"].get("MainThread", []):
        print(f"  {t['ms']:6.2f}  {t['stage']:<24} {t['frame']}")
    jpeg, ort = plain["between_ms"]["decode (JPEG)"], plain["between_ms"]["inference (ORT)"]
    print(
        f"floors timed between the unsampled requests: JPEG {jpeg:.1f} ms, ORT alone {ort:.1f} ms "
        f"(before the server started: {floor_of['decode (JPEG)']['wall_ms']:.1f} and "
        f"{floor_of['inference (ORT)']['wall_ms']:.1f} ms); the bars use these and the unsampled run"
    )
    bar = jpeg + ort + 3.0
    print(f"bar: /plan p50 {plain['p50_ms']:.1f} ms <= JPEG floor {jpeg:.1f} + ORT alone {ort:.1f} + 3 = "
          f"{bar:.1f} ms: {'met' if plain['p50_ms'] <= bar else 'missed'}")  # fmt: skip
    print(
        f"bar: in-server inference {u['inference_ms']:.1f} ms within 10% of ORT alone {ort:.1f} ms: "
        f"{u['inference_ms'] / ort:.2f}x, {'met' if u['inference_ms'] <= 1.1 * ort else 'missed'}"
    )
    print(f"ORT in the server's rhythm (each run right after a decode, in its own thread, no HTTP): "
          f"{rhythm_ms:.1f} ms, {rhythm_ms / floor_of['inference (ORT)']['wall_ms']:.2f}x ORT alone back to "
          "back (both before the server started)")  # fmt: skip
    print(f"server decode alone {server_decode['wall_ms']:.1f} ms vs its JPEG floor "
          f"{floor_of['decode (JPEG)']['wall_ms']:.1f} ms (both before the server started); in the server "
          f"{u['decode_ms']:.1f} ms")  # fmt: skip


if __name__ == "__main__":
    sys.exit(main())
