"""``python -m loadtest soak [--duration 30m] [--rate 6] [--bad-share 0.1] [--out DIR]``: steady
open-loop traffic for a long time, a share of it malformed, against a dima-serve started here.

Every ``--window`` seconds: good plans per second, p50 and p99 latency (from each request's due
time, so a stall is never hidden), errors by code, and the server's RSS. At the end: 5xx count,
admitted requests lost (a good request answered neither 200 nor a refusal: 504, no connection,
no answer), and RSS growth from the end of the warm-up (the first tenth) to the end. Writes
DIR/soak.json and DIR/soak.png. Exit 1 on any 5xx other than a refusal or any lost request.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np

from loadtest.frames import Bodies, add_frames_args, chosen_frames, load_keyframes
from loadtest.openloop import run_open_loop
from loadtest.overload import Rss
from loadtest.server import launch

BAD = -1  # k of a malformed request in the rows


def bad_bodies(bodies: Bodies) -> list[tuple[bytes, str]]:
    """Malformed /plan requests a rig's bug might send: (body, content type)."""
    good = bodies.body(0, "bad")
    return [
        (good.replace(b"CAM_BACK_LEFT", b"CAM_ROOF_LEFT", 1), bodies.content_type),  # unknown camera
        (good[: len(good) // 2], bodies.content_type),  # cut short
        (good.replace(b'"command": "', b'"command": "x', 1), bodies.content_type),  # bad meta
        (b'{"command": "left", "images": {"CAM_FRONT": "@@"}}', "application/json"),
        (b"\xff\xd8\xff" * 1000, "image/jpeg"),  # not multipart at all
    ]


def add_parser(sub) -> None:
    from loadtest.cli import duration  # the CLI's own parsers; cli imports this module

    s = sub.add_parser("soak", help="steady traffic with bad requests mixed in, for a long time",
                       description=__doc__)  # fmt: skip
    s.add_argument("--duration", type=duration, default=1800.0, help="e.g. 30m, 2m, 90s")
    s.add_argument("--rate", type=float, default=6.0, help="requests per second (good and bad)")
    s.add_argument("--bad-share", type=float, default=0.1)
    s.add_argument("--window", type=float, default=30.0, help="seconds per row of the timeline")
    s.add_argument("--threads", type=int, default=2, help="ONNX Runtime threads of the service")
    s.add_argument("--model-dir", type=Path, default=Path("artifacts"))
    s.add_argument("--out", type=Path, default=Path("runs/soak"))
    add_frames_args(s)


def timeline(rows: list[list], t0: float, window: float, rss: list[tuple[float, float]]) -> list[dict]:
    out = []
    end = max(r[0] for r in rows)
    for w0 in np.arange(t0, end + 1e-9, window):
        inside = [r for r in rows if w0 <= r[0] < w0 + window]
        good = [r[1] * 1e3 for r in inside if r[3] != BAD and r[2] == 200]
        codes: dict[str, int] = {}
        for r in inside:
            codes[str(r[2])] = codes.get(str(r[2]), 0) + 1
        mem = [m for t, m in rss if w0 <= t < w0 + window]
        p50, p99 = np.percentile(good, [50, 99]) if good else (None, None)
        out.append({"t_s": float(w0 - t0), "good_per_s": len(good) / window, "p50_ms": p50, "p99_ms": p99,
                    "codes": codes, "rss_mb": max(mem) if mem else None})  # fmt: skip
    return out


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = [r["t_s"] / 60 for r in rows]
    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    a.plot(t, [r["p50_ms"] for r in rows], label="p50")
    a.plot(t, [r["p99_ms"] for r in rows], label="p99")
    a.set_ylabel("good /plan latency (ms)")
    a.legend()
    b.plot(t, [r["rss_mb"] for r in rows], color="tab:red")
    b.set_ylabel("server RSS (MB)")
    b.set_xlabel("minutes")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(args) -> int:
    bodies = Bodies(load_keyframes(chosen_frames(args)))
    bad = bad_bodies(bodies)
    is_bad = np.random.default_rng(0).random(int(args.duration * args.rate) + 1)  # seeded: runs compare
    proc, url = launch(args.model_dir, ["tiny"], args.threads)
    samples: list[tuple[float, float]] = []
    stop = threading.Event()
    try:
        rss = Rss(proc.pid)

        def sample():
            while not stop.wait(1.0):
                samples.append((time.monotonic(), rss.now_mb()))

        threading.Thread(target=sample, daemon=True).start()

        def make(i: int):
            if is_bad[i % len(is_bad)] < args.bad_share:
                body, ctype = bad[i % len(bad)]
                return "/plan?model=tiny", body, {"content-type": ctype}, BAD
            k = i % len(bodies)
            stream = f"soak-{i % 4}-lap{i // (4 * len(bodies))}"
            return "/plan?model=tiny", bodies.body(k, stream), {"content-type": bodies.content_type}, k

        print(f"soak: {args.rate:g} req/s for {args.duration / 60:.1f} min, {args.bad_share:.0%} malformed",
              flush=True)  # fmt: skip
        run = run_open_loop(url, make, args.rate, args.duration, max_requests=10_000_000, max_in_flight=64)
    finally:
        stop.set()
        proc.terminate()
        proc.wait(30)
    rows = run.rows
    line = timeline(rows, run.start, args.window, samples)
    fives = sum(1 for r in rows if r[2] >= 500 and r[2] != 503)
    lost = sum(1 for r in rows if r[3] != BAD and r[2] not in (200, 503))
    bad_not_4xx = sum(1 for r in rows if r[3] == BAD and not 400 <= r[2] < 500)
    warm = [m for t, m in samples if t <= run.start + args.duration / 10]
    growth = (samples[-1][1] - warm[-1]) / warm[-1] if warm and samples else None
    result = {"rate": args.rate, "duration_s": args.duration, "bad_share": args.bad_share,
              "requests": len(rows), "five_xx": fives, "lost": lost, "bad_not_4xx": bad_not_4xx,
              "refused_503": sum(1 for r in rows if r[2] == 503),
              "rss_after_warmup_mb": warm[-1] if warm else None,
              "rss_end_mb": samples[-1][1] if samples else None,
              "rss_growth": growth, "timeline": line}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "soak.json").write_text(json.dumps(result, indent=1))
    plot(line, args.out / "soak.png")
    for r in line:
        p50 = "-" if r["p50_ms"] is None else f"{r['p50_ms']:.0f}"
        p99 = "-" if r["p99_ms"] is None else f"{r['p99_ms']:.0f}"
        print(f"  {r['t_s'] / 60:5.1f} min: {r['good_per_s']:.2f} good/s, p50 {p50} ms, p99 {p99} ms, "
              f"codes {r['codes']}, RSS {r['rss_mb']} MB")  # fmt: skip
    pct = "-" if growth is None else f"{100 * growth:+.1f}%"
    print(f"soak: {len(rows)} requests, {fives} 5xx, {lost} admitted lost, {bad_not_4xx} bad not 4xx, "
          f"RSS after warm-up {result['rss_after_warmup_mb']} MB -> end {result['rss_end_mb']} MB ({pct}); "
          f"wrote {args.out}/soak.json, soak.png")  # fmt: skip
    return 1 if fives or lost or bad_not_4xx else 0
