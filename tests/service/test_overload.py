"""Overload and broken deployments over real HTTP: a full queue (503), a missed deadline (504), a
corrupt model file (not ready, and a log line that says which file)."""

import concurrent.futures
import io
import json
import logging
import shutil
import time

import httpx
import numpy as np
import pytest
from PIL import Image

from model.world.camera import CAMERAS
from service.settings import Settings
from tests.service.conftest import Server, multipart, wait_for
from tests.service.test_v2 import _inputs

META = {"command": "straight"}


def small_pngs(frame: dict[str, bytes]) -> dict[str, bytes]:
    """The frame at the model's own size, as PNG: nearly free to decode, so requests pile up fast."""
    out = {}
    for cam, data in frame.items():
        buf = io.BytesIO()
        Image.open(io.BytesIO(data)).resize((48, 32)).save(buf, "PNG")
        out[cam] = buf.getvalue()
    return out


def binary_body(batch: int) -> tuple[bytes, int]:
    """A KServe V2 request body in the binary extension, and its JSON header's length."""
    tensors = _inputs(batch)
    arrays = [np.asarray(t["data"], {"UINT8": np.uint8, "FP32": np.float32, "INT64": np.int64}[t["datatype"]])
              for t in tensors]  # fmt: skip
    for t, a in zip(tensors, arrays, strict=True):
        t["parameters"] = {"binary_data_size": a.nbytes}
        del t["data"]
    head = json.dumps({"inputs": tensors, "outputs": [{"name": "trajectory"}]}).encode()
    return head + b"".join(a.tobytes() for a in arrays), len(head)


def binary_infer(url: str, batch: int) -> httpx.Response:
    """A KServe V2 request in the binary extension: it holds an inference thread for a while."""
    body, head = binary_body(batch)
    return httpx.post(f"{url}/v2/models/tiny/infer", content=body, timeout=60,
                      headers={"Inference-Header-Content-Length": str(head)})  # fmt: skip


def gauge(url: str, series: str) -> float:
    for line in httpx.get(f"{url}/metrics").text.splitlines():
        if line.startswith(series + " "):
            return float(line.split()[-1])
    return 0.0


def test_a_full_lane_answers_503_at_once_and_plans_go_before_bulk_rows(model_repo, scene_jpegs):
    settings = Settings(model_dir=model_repo, models=["tiny"], ort_threads=1, max_batch=1, queue_size=64,
                        deadline_ms=60_000, warmup_runs=0)  # fmt: skip
    frame = small_pngs(scene_jpegs[0])
    with Server(settings) as s, concurrent.futures.ThreadPoolExecutor(12) as pool:
        # a raw-tensor batch of 63 frames fills all but one of the bulk lane's 64
        hog = pool.submit(binary_infer, s.url, 63)
        deadline = time.monotonic() + 30
        while gauge(s.url, 'dima_queue_depth{model="tiny"}') < 63 and time.monotonic() < deadline:
            time.sleep(0.002)
        full = binary_infer(s.url, 2)
        assert full.status_code == 503 and full.json()["reason"] == "queue_full", full.text
        assert int(full.headers["Retry-After"]) >= 1 and "63 bulk (V2) frames" in full.json()["error"]

        def plan():
            files = [(c, (f"{c}.png", frame[c], "image/png")) for c in CAMERAS]
            files.append(("meta", ("meta.json", json.dumps(META), "application/json")))
            return httpx.post(f"{s.url}/plan", files=files, timeout=60)

        # /plan has its own lane and goes before bulk rows: answered while the hog is still running
        answers = list(pool.map(lambda _: plan(), range(4)))
        assert [r.status_code for r in answers] == [200] * 4
        assert hog.result().status_code == 200
        assert binary_infer(s.url, 65).status_code == 400  # more frames than a lane ever admits: split it
        failures = httpx.get(f"{s.url}/metrics").text
        assert '{endpoint="/v2/models/{name}/infer",reason="queue_full"}' in failures


def test_a_request_past_its_deadline_gets_504(model_repo, scene_jpegs):
    settings = Settings(model_dir=model_repo, models=["tiny"], ort_threads=1, deadline_ms=0.5, warmup_runs=0)
    with Server(settings) as s:
        r = httpx.post(f"{s.url}/plan", timeout=30, **multipart(scene_jpegs[0], META))
        assert r.status_code == 504 and r.json()["reason"] == "deadline" and " ms" in r.json()["detail"]
        assert httpx.get(f"{s.url}/healthz").status_code == 200


class Lines(logging.Handler):
    def __init__(self):
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record):
        self.lines.append(record.getMessage())


@pytest.mark.parametrize("damage", ["flipped_bytes", "not_onnx_with_matching_sha"])
def test_a_corrupt_model_file_keeps_the_service_unready_and_says_why(model_repo, tmp_path, damage):
    repo = tmp_path / "repo"
    shutil.copytree(model_repo / "tiny", repo / "tiny")
    graph = repo / "tiny" / "planner.onnx"
    data = bytearray(graph.read_bytes())
    if damage == "flipped_bytes":
        data[len(data) // 2 : len(data) // 2 + 64] = bytes(64)
        graph.write_bytes(bytes(data))
    else:  # someone rewrote the manifest too: the sha matches, the graph does not parse
        import hashlib

        graph.write_bytes(b"not an onnx graph")
        manifest = json.loads((repo / "tiny" / "manifest.json").read_text())
        manifest["files"]["planner.onnx"] = hashlib.sha256(b"not an onnx graph").hexdigest()
        (repo / "tiny" / "manifest.json").write_text(json.dumps(manifest))
    lines = Lines()
    logging.getLogger("dima.service").addHandler(lines)
    settings = Settings(model_dir=repo, models=["tiny"], ort_threads=1, warmup_runs=0)
    try:
        server = Server(settings)
        server.thread.start()
        assert wait_for(server.url, "/healthz", 30)  # up, and never ready
        r = httpx.get(f"{server.url}/readyz")
        assert r.status_code == 503 and not r.json()["ready"]
        assert "planner.onnx" in r.json()["errors"]["tiny"]
        assert httpx.get(f"{server.url}/v2/health/ready").status_code == 503
        r = httpx.post(f"{server.url}/plan", timeout=30, **multipart({c: b"" for c in CAMERAS}, META))
        assert r.status_code == 503 and r.json()["reason"] == "not_ready"
        logged = [line for line in lines.lines if "tiny did not load" in line and "planner.onnx" in line]
        assert logged, lines.lines
    finally:
        logging.getLogger("dima.service").removeHandler(lines)
        server.server.should_exit = True
        server.thread.join(10)
