"""What the service costs on top of ONNX Runtime: ``python -m service.bench [--model_dir artifacts]
[--models tiny base] [--runs 100] [--threads 2] [--json out.json]``.

For each model and two kinds of frame (model-size PNGs, camera-size 1600x900 JPEGs, both made
from ``examples/frame0``): p50/p99 of the very same frame planned by ONNX Runtime alone (decoded
once, then ``session.run``), then p50/p99 of ``POST /plan`` over HTTP from one sequential client
against a real ``dima-serve`` process started with the same threads; their ratio, and the
server's own breakdown (decode, queue, inference) from the responses. Two more rows per model
post the decoded tensors themselves to ``/v2/models/{name}/infer`` (KServe V2 with the binary
tensor extension: no image codec on either side), against the same ``session.run``: once from
``tritonclient.http``, the client V2 users run, and once from httpx, whose own cost per request
(about 0.8 ms more than tritonclient's for this body on an echo server, measured here) is the
client's, not the server's. ONNX Runtime alone (in this process, the server idle) and the
requests run in alternating blocks of a tenth of ``--runs``, never at once: on two cores they would
skew each other, and apart in time a shared host's drift lands in the ratio (compare within a run).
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
from collections.abc import Callable, Iterator
from contextlib import contextmanager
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
V2_CLIENTS = {"tensors, /v2 infer (tritonclient)": "tritonclient", "tensors, /v2 infer (httpx)": "httpx"}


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


def alternate(model: ServedModel, item: PlanInput, send: Callable[[], dict | None], runs: int,
              blocks: int = 10) -> dict:  # fmt: skip
    """``runs`` calls each of ``session.run`` on the decoded frame (ONNX Runtime alone, the service's
    own feed) and of ``send`` (one request to the server), in alternating blocks, so both meet the
    host in the same minutes; the first few of each warm the caches and the connection. ->
    {"ort": seconds, "times": seconds, "server_ms": the median of each server timing, or None}."""
    for _ in range(5):
        model.run([item])
        send()
    ort, times, server = [], [], []
    per_block = max(1, runs // blocks)
    with tqdm(total=2 * runs, desc=f"ORT alone / server {model.name}", unit="call", leave=False) as bar:
        while len(times) < runs:
            n = min(per_block, runs - len(times))
            for _ in range(n):
                t = time.perf_counter()
                model.run([item])
                ort.append(time.perf_counter() - t)
            for _ in range(n):
                t = time.perf_counter()
                timing = send()
                times.append(time.perf_counter() - t)
                if timing is not None:
                    server.append(timing)
            bar.update(2 * n)
    med = {k: float(np.median([s[k] for s in server])) for k in server[0]} if server else None
    return {"ort": ort, "times": times, "server_ms": med}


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


@contextmanager
def plan_sender(url: str, model: str, frames: dict[str, bytes], meta: PlanMeta) -> Iterator[Callable]:
    """A call that sends one ``POST /plan`` (httpx, one connection kept alive) and returns the
    server's timing breakdown."""
    import httpx

    kind = "image/jpeg" if frames[CAMERAS[0]].startswith(b"\xff\xd8") else "image/png"
    files = [(cam, (cam, data, kind)) for cam, data in frames.items()]
    files.append(("meta", ("meta.json", meta.model_dump_json(exclude_none=True), "application/json")))
    with httpx.Client(base_url=url, timeout=30) as client:

        def send() -> dict:
            r = client.post("/plan", params={"model": model}, files=files)
            if r.status_code != 200:
                raise RuntimeError(f"/plan answered {r.status_code}: {r.text[:300]}")
            return r.json()["timing"]

        yield send


def v2_body(feed: dict[str, np.ndarray]) -> tuple[bytes, dict[str, str]]:
    """A binary-tensor V2 request (Triton's extension, as ``tritonclient.http`` sends it) asking
    for the trajectory alone."""
    inputs = [{"name": k, "shape": list(v.shape), "datatype": DTYPES[v.dtype.name],
               "parameters": {"binary_data_size": v.nbytes}} for k, v in feed.items()]  # fmt: skip
    head = json.dumps({"inputs": inputs, "outputs": [{"name": "trajectory"}]}).encode()
    body = head + b"".join(np.ascontiguousarray(v).tobytes() for v in feed.values())
    headers = {"Inference-Header-Content-Length": str(len(head)), "Content-Type": "application/octet-stream"}
    return body, headers


@contextmanager
def v2_sender(url: str, model: str, feed: dict[str, np.ndarray], client: str) -> Iterator[Callable]:
    """A call that sends one V2 infer of the raw tensors (one connection, kept alive) from
    ``client``: ``tritonclient``, the protocol's own client (its C HTTP transport; it builds the
    body from the arrays each call, as a user's code does), or ``httpx`` posting a ready body, the
    client the ``/plan`` rows use. V2 answers carry no timing breakdown: it returns None."""
    if client == "tritonclient":
        import tritonclient.http as triton

        inputs = []
        for name, value in feed.items():
            tensor = triton.InferInput(name, list(value.shape), DTYPES[value.dtype.name])
            tensor.set_data_from_numpy(np.ascontiguousarray(value), binary_data=True)
            inputs.append(tensor)
        outputs = [triton.InferRequestedOutput("trajectory", binary_data=True)]
        conn = triton.InferenceServerClient(url.removeprefix("http://"), connection_timeout=30)

        def send() -> None:  # tritonclient raises on an error answer
            conn.infer(model, inputs, outputs=outputs)

        try:
            yield send
        finally:
            conn.close()
        return
    import httpx

    body, headers = v2_body(feed)
    with httpx.Client(base_url=url, timeout=30) as conn:

        def send() -> None:
            r = conn.post(f"/v2/models/{model}/infer", content=body, headers=headers)
            if r.status_code != 200:
                raise RuntimeError(f"/v2 infer answered {r.status_code}: {r.text[:300]}")

        yield send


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
    models = {name: ServedModel(args.model_dir / name, args.threads) for name in args.models}
    frames = {(name, kind): data for name, model in models.items()
              for kind, data in (("png model-size", model_size_pngs(cameras, model.image_size)),
                                 ("jpeg 1600x900", cameras))}  # fmt: skip
    cases: dict[tuple[str, str], dict] = {}
    proc, url = start_server(args.model_dir, args.models, args.threads)
    try:
        for name, model in models.items():
            for kind in ("png model-size", "jpeg 1600x900"):
                item = decoded(model, frames[name, kind], meta)
                with plan_sender(url, name, frames[name, kind], meta) as send:
                    cases[name, kind] = alternate(model, item, send, args.runs)
            # the model-size PNG frame again, as the tensors a V2 client sends
            item = decoded(model, frames[name, "png model-size"], meta)
            for kind, client in V2_CLIENTS.items():
                with v2_sender(url, name, model.feed([item]), client) as send:
                    cases[name, kind] = alternate(model, item, send, args.runs)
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
