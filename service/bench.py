"""What the service costs on top of ONNX Runtime: ``python -m service.bench [--model_dir artifacts]
[--models tiny base] [--runs 100] [--threads 2] [--json out.json]``.

For each model and two kinds of frame (model-size PNGs, camera-size 1600x900 JPEGs, both made
from ``examples/frame0``): p50/p99 of the very same frame planned by ONNX Runtime alone (decoded
once, then ``session.run``), then p50/p99 of ``POST /plan`` over HTTP from one sequential client
against a real ``dima-serve`` process started with the same threads; their ratio, and the
server's own breakdown (decode, queue, inference) from the responses. A third row per model
posts the decoded tensors themselves to ``/v2/models/{name}/infer`` (KServe V2 with the binary
tensor extension: no image codec on either side), against the same ``session.run``. The two
halves run one after the other, never at once: on two cores they would skew each other.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from PIL import Image
from tqdm import tqdm

from model.world.camera import CAMERAS
from service.models import PlanInput, ServedModel
from service.planning import decode_frames
from service.schemas import PlanMeta
from service.tensors import DTYPES

EXAMPLE = Path(__file__).resolve().parent.parent / "examples" / "frame0"
V2 = "tensors, /v2 infer"


def camera_frames(folder: Path = EXAMPLE) -> dict[str, bytes]:
    return {cam: (folder / f"{cam}.jpg").read_bytes() for cam in CAMERAS}


def model_size_pngs(frames: dict[str, bytes], size: tuple[int, int]) -> dict[str, bytes]:
    """The camera JPEGs resized to the model's input (H, W) and saved as PNG."""
    out = {}
    for cam, data in frames.items():
        buf = io.BytesIO()
        Image.open(io.BytesIO(data)).convert("RGB").resize(size[::-1], Image.BILINEAR).save(buf, "PNG")
        out[cam] = buf.getvalue()
    return out


def percentiles(seconds: list[float]) -> tuple[float, float]:
    """(p50, p99) in ms."""
    return float(np.percentile(seconds, 50) * 1e3), float(np.percentile(seconds, 99) * 1e3)


def decoded(model: ServedModel, frames: dict[str, bytes], meta: PlanMeta) -> PlanInput:
    images, ego2img = decode_frames(model, frames, meta)
    return PlanInput(images, ego2img, meta.command_index, np.asarray(meta.ego_status, np.float32), None)


def ort_alone(model: ServedModel, item: PlanInput, runs: int) -> list[float]:
    """Seconds per ``session.run`` of the decoded frame, after a warm-up; the service's own feed."""
    for _ in range(5):
        model.run([item])
    times = []
    for _ in tqdm(range(runs), desc=f"ORT {model.name}", unit="run", leave=False):
        t = time.perf_counter()
        model.run([item])
        times.append(time.perf_counter() - t)
    return times


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_server(model_dir: Path, models: list[str], threads: int, extra: tuple[str, ...] = ()
                 ) -> tuple[subprocess.Popen, str]:  # fmt: skip
    """``dima-serve`` on a free port (``extra``: more of its flags), once ``/readyz`` answers 200."""
    port = free_port()
    cmd = [sys.executable, "-m", "service", "--model_dir", str(model_dir), "--models", json.dumps(models),
           "--port", str(port), "--ort_threads", str(threads), *extra]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    url = f"http://127.0.0.1:{port}"
    import httpx

    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"dima-serve exited: {proc.stderr.read()[-2000:]}")
        try:
            if httpx.get(f"{url}/readyz", timeout=1).status_code == 200:
                return proc, url
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    proc.kill()
    raise RuntimeError("dima-serve did not become ready in 120 s")


def over_http(url: str, model: str, frames: dict[str, bytes], meta: PlanMeta, runs: int) -> dict:
    """Client-side seconds per ``POST /plan`` (one connection, kept alive), and the server's timings."""
    import httpx

    kind = "image/jpeg" if frames[CAMERAS[0]].startswith(b"\xff\xd8") else "image/png"
    files = [(cam, (cam, data, kind)) for cam, data in frames.items()]
    files.append(("meta", ("meta.json", meta.model_dump_json(exclude_none=True), "application/json")))
    times, server = [], []
    with httpx.Client(base_url=url, timeout=30) as client:
        for i in tqdm(range(runs + 5), desc=f"HTTP {model}", unit="req", leave=False):
            t = time.perf_counter()
            r = client.post("/plan", params={"model": model}, files=files)
            took = time.perf_counter() - t
            if r.status_code != 200:
                raise RuntimeError(f"/plan answered {r.status_code}: {r.text[:300]}")
            if i >= 5:  # the first few warm the connection and the caches
                times.append(took)
                server.append(r.json()["timing"])
    med = {k: float(np.median([s[k] for s in server])) for k in server[0]}
    return {"times": times, "server_ms": med}


def v2_body(feed: dict[str, np.ndarray]) -> tuple[bytes, dict[str, str]]:
    """A binary-tensor V2 request (Triton's extension, as ``tritonclient.http`` sends it) asking
    for the trajectory alone."""
    inputs = [{"name": k, "shape": list(v.shape), "datatype": DTYPES[v.dtype.name],
               "parameters": {"binary_data_size": v.nbytes}} for k, v in feed.items()]  # fmt: skip
    head = json.dumps({"inputs": inputs, "outputs": [{"name": "trajectory"}]}).encode()
    body = head + b"".join(np.ascontiguousarray(v).tobytes() for v in feed.values())
    headers = {"Inference-Header-Content-Length": str(len(head)), "Content-Type": "application/octet-stream"}
    return body, headers


def over_v2(url: str, model: str, feed: dict[str, np.ndarray], runs: int) -> dict:
    """Client-side seconds per V2 infer of the raw tensors (one connection, kept alive)."""
    import httpx

    body, headers = v2_body(feed)
    times = []
    with httpx.Client(base_url=url, timeout=30) as client:
        for i in tqdm(range(runs + 5), desc=f"V2 {model}", unit="req", leave=False):
            t = time.perf_counter()
            r = client.post(f"/v2/models/{model}/infer", content=body, headers=headers)
            took = time.perf_counter() - t
            if r.status_code != 200:
                raise RuntimeError(f"/v2 infer answered {r.status_code}: {r.text[:300]}")
            if i >= 5:
                times.append(took)
    return {"times": times, "server_ms": None}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m service.bench", description=__doc__.split("\n")[0])
    p.add_argument("--model_dir", type=Path, default=Path("artifacts"))
    p.add_argument("--models", nargs="+", default=["tiny", "base"])
    p.add_argument("--runs", type=int, default=100)
    p.add_argument("--threads", type=int, default=2, help="ONNX Runtime threads, alone and in the server")
    p.add_argument("--json", type=Path, help="write the rows here too")
    args = p.parse_args(argv)
    missing = [m for m in args.models if not (args.model_dir / m / "planner.onnx").is_file()]
    if missing:
        print(f"no planner.onnx for {missing} under {args.model_dir} (run python -m export)", file=sys.stderr)
        return 2
    meta_json = json.loads((EXAMPLE / "meta.json").read_text())
    meta = PlanMeta(command=meta_json["command"], ego_status=meta_json["ego_status"])
    cameras = camera_frames()
    cases: dict[tuple[str, str], dict] = {}
    for name in args.models:
        model = ServedModel(args.model_dir / name, args.threads)
        items = {}
        for kind, frames in (("png model-size", model_size_pngs(cameras, model.image_size)),
                             ("jpeg 1600x900", cameras)):  # fmt: skip
            items[kind] = item = decoded(model, frames, meta)
            cases[name, kind] = {"frames": frames, "ort": ort_alone(model, item, args.runs)}
        # the model-size PNG frame again, as the tensors a V2 client sends
        item = items["png model-size"]
        cases[name, V2] = {"feed": model.feed([item]), "ort": ort_alone(model, item, args.runs)}
        del model
    proc, url = start_server(args.model_dir, args.models, args.threads)
    try:
        for (name, kind), case in cases.items():
            if kind == V2:
                case |= over_v2(url, name, case["feed"], args.runs)
            else:
                case |= over_http(url, name, case["frames"], meta, args.runs)
    finally:
        proc.terminate()
        proc.wait(10)
    print(f"{os.cpu_count()} CPUs, ONNX Runtime {args.threads} threads, {args.runs} runs, one client")
    print("| model | frames | ORT p50 / p99 ms | /plan p50 / p99 ms | p50 ratio | server decode / queue / "
          "inference ms |")  # fmt: skip
    print("|---|---|---:|---:|---:|---:|")
    rows = []
    for (name, kind), case in cases.items():
        o50, o99 = percentiles(case["ort"])
        h50, h99 = percentiles(case["times"])
        s = case["server_ms"]
        rows.append({"model": name, "frames": kind, "ort_p50_ms": o50, "ort_p99_ms": o99, "http_p50_ms": h50,
                     "http_p99_ms": h99, "ratio_p50": h50 / o50, "server_ms": s})  # fmt: skip
        inside = "-" if s is None else f"{s['decode_ms']:.1f} / {s['queue_ms']:.1f} / {s['inference_ms']:.1f}"
        print(f"| {name} | {kind} | {o50:.1f} / {o99:.1f} | {h50:.1f} / {h99:.1f} | {h50 / o50:.2f} "
              f"| {inside} |")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps({"threads": args.threads, "runs": args.runs, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
