"""/plan?mode=dual on a real uvicorn server: a stage-2 model whose folder has dual.onnx plans with
both branches (the vision head's plan and the MLLM head's, from the max-pooled features), keeps
the stream state as vision mode does, and says so in /v1/models; a model without dual.onnx
answers 409 and goes on serving; and the shipped DiMA-Tiny plans a real scene in dual mode."""

from pathlib import Path

import httpx
import numpy as np
import pytest

from model.world.classes import COMMANDS
from model.world.dataset import SceneRenderer, make_scene
from service.settings import Settings
from tests.service.conftest import Server, jpeg_frame, multipart, waypoints

ARTIFACTS = Path(__file__).resolve().parents[2] / "artifacts"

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


@pytest.mark.parametrize("scene", [0, 9])  # val: a turn, and following a car (the ego moves in both)
def test_shipped_dima_tiny_plans_a_scene_in_dual_mode(scene):
    """artifacts/dima_tiny on a real server, one vehicle streaming a val scene's keyframes: both
    heads' dual plans follow the expert within a third of what standing still would miss by (a
    graph that plans blind, or a head fed features it never saw, misses by about as much)."""
    samples = SceneRenderer((225, 400)).samples(make_scene("val", scene, 0), qa=False)
    settings = Settings(model_dir=ARTIFACTS, models=["dima_tiny"], ort_threads=1, warmup_runs=1)
    errors, mllm_errors, still = [], [], []
    with Server(settings) as server:
        for i, sample in enumerate(samples):
            meta = {"command": COMMANDS[int(sample["command"])], "stream_id": "car", "timestamp": 0.5 * i}
            r = post(server, jpeg_frame(sample["images"]), {"model": "dima_tiny", "mode": "dual"}, meta)
            assert r.status_code == 200, r.text
            out, expert = r.json(), sample["ego_future"]
            mllm = np.array([[w["x"], w["y"]] for w in out["mllm_waypoints"]])
            errors.append(np.linalg.norm(waypoints(out) - expert, axis=1).mean())
            mllm_errors.append(np.linalg.norm(mllm - expert, axis=1).mean())
            still.append(np.linalg.norm(expert, axis=1).mean())
    assert out["used_previous_frame"] and out["mode"] == "dual"
    assert np.mean(errors) < np.mean(still) / 3 and np.mean(mllm_errors) < np.mean(still) / 3
