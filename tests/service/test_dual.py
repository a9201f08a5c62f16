"""/plan?mode=dual on a real uvicorn server: a stage-2 model whose folder has dual.onnx plans with
both branches (the vision head's plan and the MLLM head's, from the max-pooled features), keeps
the stream state as vision mode does, and says so in /v1/models; a model without dual.onnx
answers 409 and goes on serving."""

import httpx
import numpy as np
import pytest

from service.settings import Settings
from tests.service.conftest import Server, multipart, waypoints

META = {"command": "straight"}


@pytest.fixture(scope="module")
def dual_server(dual_repo, model_repo):
    import shutil

    shutil.copytree(model_repo / "tiny", dual_repo / "tiny", dirs_exist_ok=True)
    settings = Settings(model_dir=dual_repo, models=["dima_tiny", "tiny"], ort_threads=1, max_batch=4,
                        max_batch_delay_ms=5, warmup_runs=1)  # fmt: skip
    with Server(settings) as s:
        yield s


def post(server, frame, params, meta=META):
    return httpx.post(f"{server.url}/plan", params=params, timeout=30, **multipart(frame, meta))


def test_dual_mode_plans_with_both_branches(dual_server, scene_jpegs):
    vision = post(dual_server, scene_jpegs[0], {"model": "dima_tiny"})
    dual = post(dual_server, scene_jpegs[0], {"model": "dima_tiny", "mode": "dual"})
    assert vision.status_code == 200 and dual.status_code == 200, dual.text
    v, d = vision.json(), dual.json()
    assert d["mode"] == "dual" and v["mode"] == "vision" and "mllm_waypoints" not in v
    assert len(d["mllm_waypoints"]) == 6 and [w["t"] for w in d["mllm_waypoints"]] == [
        w["t"] for w in d["waypoints"]
    ]
    mllm = np.array([[w["x"], w["y"]] for w in d["mllm_waypoints"]])
    assert not np.allclose(waypoints(d), waypoints(v)) and not np.allclose(mllm, waypoints(d))


def test_dual_mode_keeps_the_stream(dual_server, scene_jpegs):
    meta = {**META, "stream_id": "dual-1", "timestamp": 0.0}
    first = post(dual_server, scene_jpegs[0], {"model": "dima_tiny", "mode": "dual"}, meta).json()
    second = post(
        dual_server, scene_jpegs[1], {"model": "dima_tiny", "mode": "dual"}, meta | {"timestamp": 0.5}
    ).json()
    assert not first["used_previous_frame"] and second["used_previous_frame"]


def test_models_say_which_serve_dual_and_others_answer_409(dual_server, scene_jpegs):
    cards = {c["id"]: c for c in httpx.get(f"{dual_server.url}/v1/models").json()["data"]}
    assert cards["dima_tiny"]["dual"] is True and cards["tiny"]["dual"] is False
    r = post(dual_server, scene_jpegs[0], {"model": "tiny", "mode": "dual"})
    assert r.status_code == 409 and r.json()["reason"] == "dual_unavailable"
    assert post(dual_server, scene_jpegs[0], {"model": "tiny"}).status_code == 200  # still serving
    metrics = httpx.get(f"{dual_server.url}/metrics").text
    assert 'dima_frames_total{mode="dual",model="dima_tiny"}' in metrics
