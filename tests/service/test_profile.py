"""The request profile: stage attribution of sampled stacks, the floors measured alone, and the whole
run against a real dima-serve sampled by a real py-spy (figures printed only, never timed asserts)."""

import json

import httpx
import numpy as np

from model.world.camera import CAMERAS
from service import floors
from service.bench import camera_frames
from service.decode import Opened
from service.profile import OTHER, UNSEEN, main, read_raw, stage_of

ORT = "run (onnxruntime/capi/onnxruntime_inference_collection.py:266)"
POOL = "_worker (concurrent/futures/thread.py:83);run (concurrent/futures/thread.py:58)"


def test_a_stack_is_charged_to_its_innermost_stage():
    assert stage_of(f"{POOL};_run_batch (service/batcher.py:160);run_feed (service/models.py:120);{ORT}"
                    .split(";")) == "inference (ORT)"  # fmt: skip
    decode = f"{POOL};_timed_decode (service/planning.py:99);decode_frames (service/planning.py:83)"
    assert stage_of(f"{decode};decode (service/decode.py:80)".split(";")) == "decode (JPEG)"
    resize = f"{decode};decode (service/decode.py:88);resize (PIL/Image.py:2300)"
    assert stage_of(resize.split(";")) == "resize"
    form = "run (uvicorn/protocols/http/httptools_impl.py:409);post_plan (service/routers/plan.py:63)"
    assert stage_of(f"{form};read_multipart (service/routers/forms.py:30);form (starlette/requests.py:260)"
                    .split(";")) == "multipart"  # fmt: skip
    assert stage_of(form.split(";")) == "HTTP + framework"
    assert stage_of(["<module> (somewhere_else.py:1)"]) == OTHER


def test_raw_samples_are_summed_per_stage():
    raw = f"{POOL};{ORT} 7\n{POOL};decode (service/decode.py:80) 3\nnot a stack line\n{POOL};{ORT} 2\n"
    assert read_raw(raw) == {"inference (ORT)": 9, "decode (JPEG)": 3}


def test_the_multipart_floor_parses_the_body_the_client_sends():
    frames = camera_frames()
    body, ctype = floors.multipart_body(frames, '{"command": "left"}')
    parts = floors.multipart_parser(body, ctype)()
    assert parts == frames | {"meta": b'{"command": "left"}'}


def test_the_jpeg_floor_is_the_scaled_decode_the_service_resizes():
    frames = camera_frames()
    jpegs = [frames[c] for c in CAMERAS]
    scaled = floors.jpeg_scaled(jpegs, (96, 160))
    assert scaled[0].shape == (113, 200, 3)  # 1600x900 at 1/8, the largest scale covering 160x96
    resized = floors.resize_only(scaled, (96, 160))()
    np.testing.assert_array_equal(np.stack(resized), np.stack([Opened(j).decode((96, 160)) for j in jpegs]))


def test_the_echo_app_answers_under_uvicorn():
    import threading

    import uvicorn

    from tests.service.conftest import free_port

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(floors.echo, port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    try:
        for _ in range(100):
            try:
                r = httpx.post(f"http://127.0.0.1:{port}/", content=b"x" * 1_000_000, timeout=5)
                break
            except httpx.TransportError:
                import time

                time.sleep(0.05)
        assert r.status_code == 200 and r.content == floors.ECHO_BODY
    finally:
        server.should_exit = True
        thread.join(10)


def test_profile_runs_against_a_real_server_sampled_by_py_spy(model_repo, tmp_path, capsys):
    out = tmp_path / "profile.json"
    assert main(["--model_dir", str(model_repo), "--model", "tiny", "--runs", "20", "--threads", "1",
                 "--json", str(out)]) == 0  # fmt: skip
    got = json.loads(out.read_text())
    served, stages = got["served"], got["served"]["stages_ms"]
    assert served["cpu_ms"] > 0 and served["p50_ms"] > 0 and served["server_ms"]["inference_ms"] > 0
    assert stages["decode (JPEG)"] > 0  # six 1600x900 JPEGs: the sampler cannot miss them
    sampled = sum(v for k, v in stages.items() if k != UNSEEN)
    assert stages[UNSEEN] == max(0.0, served["cpu_ms"] - sampled)
    assert all(f["cpu_ms"] > 0 and f["wall_ms"] > 0 for f in got["floors"].values())
    assert got["echo"]["p50_ms"] > 0
    printed = capsys.readouterr().out
    assert "| decode (JPEG) |" in printed and "bar: /plan p50" in printed


def test_refuses_a_repository_without_the_model(tmp_path, capsys):
    assert main(["--model_dir", str(tmp_path)]) == 2
    assert "run python -m export" in capsys.readouterr().err
