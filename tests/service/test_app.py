"""The service over real HTTP (uvicorn on loopback): planning, streams, batching, bad input."""

import base64
import concurrent.futures
import json

import httpx
import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families

from model.world.camera import CAMERAS
from service.settings import Settings
from tests.service.conftest import Server, multipart, waypoints

META = {"command": "straight"}
PLUS = {"command": "left", "ego_status": [5.0, 0.0, 0.0]}


def post(server, frame, meta=META, params=None, **kw):
    return httpx.post(f"{server.url}/plan", params=params or {}, timeout=30, **multipart(frame, meta), **kw)


def test_plan_multipart_and_json_agree(server, scene_jpegs):
    frame = scene_jpegs[0]
    r = post(server, frame, params={"include": "agents,map"})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["model"] == "tiny" and body["mode"] == "vision" and body["command"] == "straight"
    assert [w["t"] for w in body["waypoints"]] == [0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
    assert set(body["timing"]) == {"decode_ms", "queue_ms", "inference_ms", "total_ms"}
    assert body["timing"]["total_ms"] >= body["timing"]["inference_ms"] > 0
    assert isinstance(body["agents"], list) and isinstance(body["map"], list)
    assert not body["used_previous_frame"]
    as_json = {"images": {c: base64.b64encode(d).decode() for c, d in frame.items()}, **META}
    r2 = httpx.post(f"{server.url}/plan", json=as_json, timeout=30)
    assert r2.status_code == 200, r2.text
    np.testing.assert_allclose(waypoints(r2.json()), waypoints(body), atol=1e-5)


def test_stream_fuses_the_previous_frame(server, scene_jpegs):
    meta = {**META, "stream_id": "car-7"}
    first = post(server, scene_jpegs[0], meta).json()
    second = post(server, scene_jpegs[1], meta).json()
    alone = post(server, scene_jpegs[1]).json()
    assert not first["used_previous_frame"] and second["used_previous_frame"]
    assert not np.allclose(waypoints(second), waypoints(alone), atol=1e-6)
    # the odometry reads the ego's motion off the two frames; a first frame has none to read
    assert "ego_motion" not in first and "ego_motion" not in alone  # None fields are left out
    assert set(second["ego_motion"]) == {"speed_m_s", "yaw_rate_rad_s"}
    assert -1.0 <= second["ego_motion"]["speed_m_s"] <= 15.5  # within the candidates' range
    metrics = httpx.get(f"{server.url}/metrics").text
    assert 'dima_stream_states{model="tiny"} 1.0' in metrics


def test_stream_id_header_fuses_as_the_body_field_and_each_response_names_its_replica(server, scene_jpegs):
    head = {"X-Stream-Id": "car-hdr"}
    first = post(server, scene_jpegs[0], headers=head)
    second = post(server, scene_jpegs[1], headers=head)
    assert first.status_code == second.status_code == 200, second.text
    assert second.json()["stream_id"] == "car-hdr" and second.json()["used_previous_frame"]
    # the body's own id fuses with the header's: one stream, however it is named
    third = post(server, scene_jpegs[2], {**META, "stream_id": "car-hdr"}, headers=head).json()
    assert third["used_previous_frame"]
    clash = post(server, scene_jpegs[3], {**META, "stream_id": "car-other"}, headers=head)
    assert clash.status_code == 422 and clash.json()["reason"] == "stream_id_conflict"
    assert "car-other" in clash.json()["detail"]
    for r in (first, clash, httpx.get(f"{server.url}/healthz")):  # answers and refusals alike
        assert r.headers["x-served-by"] == server.settings.replica


def test_stream_timestamps_fuse_only_the_next_keyframe(server, scene_jpegs):
    def send(k: int, t: float) -> dict:
        return post(server, scene_jpegs[k], {**META, "stream_id": "car-ts", "timestamp": t}).json()

    assert send(0, 100.0)["previous_frame"] == "first_frame"
    second = send(1, 100.5)
    assert second["previous_frame"] == "fused" and second["used_previous_frame"]
    late = send(2, 125.0)  # 25 s after: fused as if 0.5 s later, the plan moved; now it starts fresh
    assert late["previous_frame"] == "gap" and not late["used_previous_frame"]
    assert send(3, 125.0)["previous_frame"] == "not_after_previous"  # a repeated timestamp
    assert send(3, 125.5)["previous_frame"] == "fused"
    assert post(server, scene_jpegs[0]).json()["previous_frame"] == "no_stream"
    r = post(server, scene_jpegs[0], {**META, "stream_id": "car-ts", "timestamp": -1})
    assert r.status_code == 422 and "timestamp" in r.text


def test_a_batched_result_equals_the_result_alone(server, scene_jpegs):
    alone = [waypoints(post(server, f).json()) for f in scene_jpegs[:4]]
    with concurrent.futures.ThreadPoolExecutor(4) as pool:
        bodies = list(pool.map(lambda f: post(server, f).json(), scene_jpegs[:4]))
    assert all("batch_size" in b for b in bodies), bodies
    assert max(b["batch_size"] for b in bodies) > 1  # they did share a call
    for a, b in zip(alone, bodies, strict=True):
        np.testing.assert_allclose(waypoints(b), a, atol=1e-4)


def test_ego_status_model_needs_the_status(server, scene_jpegs):
    r = post(server, scene_jpegs[0], params={"model": "base"})
    assert r.status_code == 422 and r.json()["reason"] == "missing_ego_status"
    assert post(server, scene_jpegs[0], PLUS, params={"model": "base"}).status_code == 200


@pytest.mark.parametrize(
    "mutate, status, reason",
    [
        (lambda f, m: ({k: v for k, v in f.items() if k != "CAM_BACK"}, m), 422, "missing_camera"),
        (lambda f, m: ({**f, "CAM_ROOF": f["CAM_BACK"]}, m), 422, "unknown_camera"),
        (lambda f, m: ({**f, "CAM_FRONT": b"not an image"}, m), 422, "bad_image"),
        (lambda f, m: ({**f, "CAM_FRONT": f["CAM_FRONT"][:300]}, m), 422, "bad_image"),
        (lambda f, m: (f, {"command": "north"}), 422, "bad_meta"),
        (lambda f, m: (f, {"command": "left", "ego_status": [float("nan"), 0, 0]}), 422, "bad_meta"),
        (lambda f, m: (f, {"command": "left", "ego_status": [400.0, 0, 0]}), 422, "bad_meta"),
        (lambda f, m: (f, {"command": "left", "extra": 1}), 422, "bad_meta"),
    ],
    ids=[
        "missing-camera",
        "unknown-camera",
        "not-an-image",
        "truncated-jpeg",
        "bad-command",
        "nan-status",
        "absurd-speed",
        "unknown-field",
    ],  # fmt: skip
)
def test_bad_input_gets_a_clear_4xx_and_the_service_keeps_serving(server, scene_jpegs, mutate, status,
                                                                   reason):  # fmt: skip
    frame, meta = mutate(dict(scene_jpegs[0]), dict(META))
    r = post(server, frame, meta)
    assert r.status_code == status, r.text
    assert r.json()["reason"] == reason and r.json()["detail"]
    assert post(server, scene_jpegs[0]).status_code == 200


def test_request_level_refusals(server, scene_jpegs):
    frame = scene_jpegs[0]
    dup = multipart(frame, META)
    dup["files"].append(("CAM_FRONT", ("again.jpg", frame["CAM_FRONT"], "image/jpeg")))
    r = httpx.post(f"{server.url}/plan", timeout=30, **dup)
    assert r.status_code == 422 and r.json()["reason"] == "duplicate_camera"
    r = httpx.post(f"{server.url}/plan", content=b"hello", headers={"content-type": "text/plain"})
    assert r.status_code == 415 and r.json()["reason"] == "content_type"
    assert post(server, frame, params={"model": "huge"}).json()["reason"] == "unknown_model"
    r = post(server, frame, params={"mode": "dual"})
    assert r.status_code == 409 and "dual" in r.json()["detail"]
    r = httpx.post(f"{server.url}/plan", content=b"{", headers={"content-type": "application/json"})
    assert r.status_code == 422
    no_meta = multipart(frame, META)
    no_meta["files"] = no_meta["files"][:-1]
    assert httpx.post(f"{server.url}/plan", **no_meta).json()["reason"] == "missing_meta"
    failures = httpx.get(f"{server.url}/metrics").text
    assert 'dima_request_failures_total{endpoint="/plan",reason="duplicate_camera"} 1.0' in failures


def test_health_models_and_metrics(server, scene_jpegs):
    assert httpx.get(f"{server.url}/healthz").json() == {"status": "ok"}
    assert httpx.get(f"{server.url}/readyz").json()["ready"]
    cards = {m["id"]: m for m in httpx.get(f"{server.url}/v1/models").json()["data"]}
    assert set(cards) == {"tiny", "base"}
    assert cards["tiny"]["cameras"] == list(CAMERAS) and cards["tiny"]["image_size"] == [32, 48]
    assert cards["base"]["uses_ego_status"] and not cards["tiny"]["uses_ego_status"]
    post(server, scene_jpegs[0])
    text = httpx.get(f"{server.url}/metrics").text
    for name in ("dima_request_duration_seconds_bucket", "dima_decode_duration_seconds_bucket",
                 "dima_queue_duration_seconds_bucket", "dima_inference_duration_seconds_bucket",
                 "dima_batch_size_bucket", "dima_requests_in_flight", "dima_frames_total",
                 "dima_frames_per_second", "dima_model_info", "dima_stream_states"):  # fmt: skip
        assert name in text, name
    series = 'dima_request_duration_seconds_count{code="200",endpoint="/plan",mode="vision",model="tiny"}'
    assert series in text


def test_metrics_carry_the_standard_process_families(server):
    # prometheus_client's ProcessCollector: the names dashboards and `loadtest capacity` read
    families = {f.name: f for f in text_string_to_metric_families(httpx.get(f"{server.url}/metrics").text)}
    cpu = families["process_cpu_seconds"]
    assert cpu.type == "counter" and [s.name for s in cpu.samples] == ["process_cpu_seconds_total"]
    assert cpu.samples[0].value > 0  # this process's CPU: the server runs in a thread of it
    assert families["process_resident_memory_bytes"].samples[0].value > 2**20
    assert {"process_start_time_seconds", "process_open_fds"} <= families.keys()


def test_api_key_and_body_limit(model_repo, scene_jpegs):
    frame = scene_jpegs[0]
    limit_mb = 1.5 * sum(len(d) for d in frame.values()) / 2**20  # one frame fits, twelve front views do not
    settings = Settings(model_dir=model_repo, models=["tiny"], ort_threads=1, api_key="s3cret",
                        max_body_mb=limit_mb, warmup_runs=0)  # fmt: skip
    with Server(settings) as s:
        small = dict(frame)
        assert httpx.get(f"{s.url}/healthz").status_code == 200  # probes need no key
        assert httpx.get(f"{s.url}/metrics").status_code == 200
        r = post(s, small)
        assert r.status_code == 401 and r.json()["reason"] == "missing_api_key"
        r = post(s, small, headers={"Authorization": "Bearer nope"})
        assert r.status_code == 401 and r.json()["reason"] == "wrong_api_key"
        assert httpx.get(f"{s.url}/v1/models", headers={"Authorization": "Bearer s3cret"}).status_code == 200
        big = {**frame, "CAM_FRONT": frame["CAM_FRONT"] * 12}
        r = post(s, big, headers={"Authorization": "Bearer s3cret"})
        assert r.status_code == 413 and r.json()["reason"] == "too_large"
        # chunked upload without a length is cut off too
        chunks = iter([b"x" * int(limit_mb * 2**20 / 2)] * 3)
        headers = {"Authorization": "Bearer s3cret", "content-type": "application/json"}
        r = httpx.post(f"{s.url}/plan", content=chunks, headers=headers)
        assert r.status_code == 413
        assert json.loads(httpx.get(f"{s.url}/readyz").text)["ready"]
        # the framework's own 4xx carry a reason too, and every refusal is counted
        assert httpx.get(f"{s.url}/no/such/route").status_code == 401  # the key first, whatever the path
        key = {"Authorization": "Bearer s3cret"}
        r = httpx.get(f"{s.url}/no/such/route", headers=key)
        assert r.status_code == 404 and r.json()["reason"] == "not_found"
        r = httpx.get(f"{s.url}/plan", headers=key)
        assert r.status_code == 405 and r.json()["reason"] == "method_not_allowed"
        failures = httpx.get(f"{s.url}/metrics").text
        counted = ('{endpoint="/plan",reason="too_large"} 2.0', '{endpoint="other",reason="not_found"} 1.0',
                   '{endpoint="/plan",reason="method_not_allowed"} 1.0')  # fmt: skip
        for line in counted:
            assert "dima_request_failures_total" + line in failures, line
