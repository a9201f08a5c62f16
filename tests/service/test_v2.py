"""KServe V2 / Open Inference Protocol over real HTTP: metadata, readiness, JSON-tensor inference."""

import json
from dataclasses import replace

import httpx
import numpy as np
import pytest

from model.config import TINY
from model.planner import Planner
from model.world.camera import CameraRig


def _inputs(batch=2, h=32, w=48):
    rng = np.random.default_rng(0)
    e2i = np.stack([CameraRig.build(h, w).ego2img] * batch)
    tensors = {
        "images": ("UINT8", rng.integers(0, 256, (batch, 6, 3, h, w))),
        "ego2img": ("FP32", e2i),
        "command": ("INT64", np.arange(batch) % 3),
        "prev_bev": ("FP32", np.zeros((batch, *Planner(replace(TINY, odometry=True)).state_shape))),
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
    assert r.status_code == 400 and "images: shape" in r.json()["error"]
    r = httpx.post(f"{server.url}/v2/models/tiny/infer", json={"inputs": _inputs()[:2]}, timeout=30)
    assert r.status_code == 400 and "missing" in r.json()["error"]
    inputs = _inputs()
    inputs[1]["data"][0] = float("nan")
    r = httpx.post(f"{server.url}/v2/models/tiny/infer", content=json.dumps({"inputs": inputs}),  # NaN token
                   headers={"content-type": "application/json"}, timeout=30)  # fmt: skip
    assert r.status_code == 400 and "NaN" in r.json()["error"]


def _triton_inputs(http, batch=2):
    arrays = {t["name"]: np.asarray(t["data"]).reshape(t["shape"]) for t in _inputs(batch)}
    dtypes = {"images": np.uint8, "ego2img": np.float32, "command": np.int64, "prev_bev": np.float32,
              "has_prev": np.float32}  # fmt: skip
    inputs = []
    for name, arr in arrays.items():
        arr = arr.astype(dtypes[name])
        t = http.InferInput(name, list(arr.shape), http.np_to_triton_dtype(arr.dtype))
        inputs.append((t, arr))
    return inputs


def test_tritonclient_binary_and_json_agree(server):
    """The standard client, as a user would call it: binary tensors (its default) and JSON."""
    import tritonclient.http as http

    client = http.InferenceServerClient(server.url.removeprefix("http://"))
    assert client.is_server_live() and client.is_server_ready() and client.is_model_ready("tiny")
    assert client.get_model_metadata("tiny")["platform"] == "onnxruntime_onnx"
    results = {}
    for binary in (True, False):
        inputs = _triton_inputs(http)
        for t, arr in inputs:
            t.set_data_from_numpy(arr, binary_data=binary)
        outputs = [http.InferRequestedOutput("trajectory", binary_data=binary)]
        results[binary] = client.infer("tiny", [t for t, _ in inputs], outputs=outputs).as_numpy("trajectory")
    assert results[True].shape == (2, 6, 2) and results[True].dtype == np.float32
    np.testing.assert_allclose(results[True], results[False], atol=1e-6)
    every = client.infer("tiny", _bound(http))  # no outputs named: all of them, binary
    assert every.as_numpy("bev").shape == (2, *Planner(replace(TINY, odometry=True)).state_shape)
    np.testing.assert_allclose(every.as_numpy("trajectory"), results[True], atol=1e-6)


def _bound(http):
    inputs = _triton_inputs(http)
    for t, arr in inputs:
        t.set_data_from_numpy(arr)
    return [t for t, _ in inputs]


def test_binary_request_that_does_not_add_up_is_refused(server):
    head = json.dumps({"inputs": [{"name": "has_prev", "shape": [1], "datatype": "FP32",
                                   "parameters": {"binary_data_size": 4}}]}).encode()  # fmt: skip
    for length, body in ((str(len(head)), head + b"\0\0"), ("999999", head), ("x", head)):
        r = httpx.post(f"{server.url}/v2/models/tiny/infer", content=body, timeout=30,
                       headers={"Inference-Header-Content-Length": length})  # fmt: skip
        assert r.status_code == 400 and r.json()["reason"] == "bad_tensor", r.text
    assert httpx.get(f"{server.url}/v2/health/ready").status_code == 200


@pytest.mark.parametrize("command", [3, 7, -1, -4, 2**40])
def test_command_out_of_range_is_a_400_not_a_500(server, command):
    inputs = _inputs()
    next(t for t in inputs if t["name"] == "command")["data"][0] = command
    r = httpx.post(f"{server.url}/v2/models/tiny/infer", json={"inputs": inputs}, timeout=30)
    assert r.status_code == 400 and "command" in r.json()["error"], r.text


def test_binary_infinity_and_bad_has_prev_are_refused(server):
    for name, value in (("ego2img", np.inf), ("has_prev", 2.0), ("prev_bev", -np.inf)):
        inputs = _inputs()
        next(t for t in inputs if t["name"] == name)["data"][0] = value
        body = json.dumps({"inputs": inputs}, allow_nan=True).replace("Infinity", "1e999")  # JSON has no inf
        r = httpx.post(f"{server.url}/v2/models/tiny/infer", content=body,
                       headers={"content-type": "application/json"}, timeout=30)  # fmt: skip
        assert r.status_code == 400 and name in r.json()["error"], (name, r.text)


def test_non_ascii_digit_header_length_is_a_400(server):
    """ "²" passes str.isdigit and then fails int(): it used to reach a 500."""
    head = json.dumps({"inputs": []}).encode()
    r = httpx.post(
        f"{server.url}/v2/models/tiny/infer",
        content=head,
        timeout=30,
        headers={"Inference-Header-Content-Length": b"\xb2"},
    )  # latin-1 "²"
    assert r.status_code == 400 and r.json()["reason"] == "bad_tensor", r.text


def test_v2_errors_reach_tritonclient_as_its_own_exception(server):
    """The protocol's {"error": ...} body: tritonclient raises InferenceServerException with it."""
    import tritonclient.http as triton
    from tritonclient.utils import InferenceServerException

    client = triton.InferenceServerClient(server.url.removeprefix("http://"))
    inputs = _bound(triton)
    command = next(t for t in inputs if t.name() == "command")
    command.set_data_from_numpy(np.array([5, 0], np.int64))
    with pytest.raises(InferenceServerException, match="command"):
        client.infer("tiny", inputs)


def test_tritonclient_server_metadata_model_config_and_statistics(server):
    import tritonclient.http as triton

    client = triton.InferenceServerClient(server.url.removeprefix("http://"))
    meta = client.get_server_metadata()
    assert meta["name"] == "dima-serve" and "statistics" in meta["extensions"]
    config = client.get_model_config("tiny")
    images = next(t for t in config["input"] if t["name"] == "images")
    assert images == {"name": "images", "data_type": "TYPE_UINT8", "dims": [6, 3, 32, 48]}
    assert config["max_batch_size"] >= 1 and any(t["name"] == "trajectory" for t in config["output"])
    before = client.get_inference_statistics("tiny")["model_stats"][0]["inference_count"]
    client.infer("tiny", _bound(triton))  # a batch of two
    stats = client.get_inference_statistics("tiny")["model_stats"][0]
    assert stats["inference_count"] == before + 2 and stats["inference_stats"]["success"]["ns"] > 0
    every = client.get_inference_statistics()["model_stats"]
    assert {s["name"] for s in every} == {"tiny", "base"}


def test_infer_served_by_the_intake_is_timed_counted_and_refused_like_any_route(server):
    """V2 infer skips FastAPI's routing (service.v2_infer): its request metrics, its failures'
    counts and the framework's own 405 for another method must not notice."""
    import tritonclient.http as triton

    client = triton.InferenceServerClient(server.url.removeprefix("http://"))
    before = httpx.get(f"{server.url}/metrics").text
    client.infer("tiny", _bound(triton))  # binary: parsed on the event loop
    r = httpx.post(f"{server.url}/v2/models/nope/infer", json={"inputs": _inputs()}, timeout=30)
    assert r.status_code == 404 and r.json()["reason"] == "unknown_model" and "tiny" in r.json()["error"]
    r = httpx.put(f"{server.url}/v2/models/tiny/infer", content=b"{}", timeout=30)
    assert r.status_code == 405 and r.json()["reason"] == "method_not_allowed"
    after = httpx.get(f"{server.url}/metrics").text

    def count(text: str, series: str) -> float:
        line = next((x for x in text.splitlines() if x.startswith(series + " ")), f"{series} 0")
        return float(line.rsplit(" ", 1)[1])

    infer = 'endpoint="/v2/models/{name}/infer"'
    timed = f'dima_request_duration_seconds_count{{code="200",{infer},mode="",model="tiny"}}'
    refused = f'dima_request_failures_total{{{infer},reason="unknown_model"}}'
    assert count(after, timed) == count(before, timed) + 1
    assert count(after, refused) == count(before, refused) + 1
