"""KServe V2 / Open Inference Protocol over real HTTP: metadata, readiness, JSON-tensor inference."""

import json

import httpx
import numpy as np

from model.world.camera import CameraRig


def _inputs(batch=2, h=32, w=48):
    rng = np.random.default_rng(0)
    e2i = np.stack([CameraRig.build(h, w).ego2img] * batch)
    tensors = {
        "images": ("UINT8", rng.integers(0, 256, (batch, 6, 3, h, w))),
        "ego2img": ("FP32", e2i),
        "command": ("INT64", np.arange(batch) % 3),
        "prev_bev": ("FP32", np.zeros((batch, 128, 20, 10))),
        "has_prev": ("FP32", np.zeros(batch)),
    }
    return [
        {"name": n, "datatype": d, "shape": list(a.shape), "data": a.ravel().tolist()}
        for n, (d, a) in tensors.items()
    ]


def test_health_and_metadata(server):
    assert httpx.get(f"{server.url}/v2/health/live").status_code == 200
    assert httpx.get(f"{server.url}/v2/health/ready").status_code == 200
    assert httpx.get(f"{server.url}/v2/models/tiny/ready").status_code == 200
    meta = httpx.get(f"{server.url}/v2/models/tiny").json()
    assert meta["platform"] == "onnxruntime_onnx" and meta["name"] == "tiny"
    images = next(t for t in meta["inputs"] if t["name"] == "images")
    assert images == {"name": "images", "datatype": "UINT8", "shape": [-1, 6, 3, 32, 48]}
    assert httpx.get(f"{server.url}/v2/models/nope").status_code == 404


def test_infer_batch_of_two(server):
    body = {"id": "r1", "inputs": _inputs(), "outputs": [{"name": "trajectory"}]}
    r = httpx.post(f"{server.url}/v2/models/tiny/infer", json=body, timeout=30)
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["id"] == "r1" and out["outputs"][0]["name"] == "trajectory"
    assert out["outputs"][0]["shape"] == [2, 6, 2] and out["outputs"][0]["datatype"] == "FP32"
    assert np.isfinite(out["outputs"][0]["data"]).all()


def test_infer_refuses_bad_tensors(server):
    inputs = _inputs()
    inputs[0]["shape"] = [2, 6, 3, 32, 47]
    r = httpx.post(f"{server.url}/v2/models/tiny/infer", json={"inputs": inputs}, timeout=30)
    assert r.status_code == 400 and "images: shape" in r.json()["detail"]
    r = httpx.post(f"{server.url}/v2/models/tiny/infer", json={"inputs": _inputs()[:2]}, timeout=30)
    assert r.status_code == 400 and "missing" in r.json()["detail"]
    inputs = _inputs()
    inputs[1]["data"][0] = float("nan")
    r = httpx.post(f"{server.url}/v2/models/tiny/infer", content=json.dumps({"inputs": inputs}),  # NaN token
                   headers={"content-type": "application/json"}, timeout=30)  # fmt: skip
    assert r.status_code == 400 and "NaN" in r.json()["detail"]
