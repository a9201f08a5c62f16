"""The request profile: stage attribution of sampled stacks, the floors measured alone, and the whole
run against a real dima-serve sampled by a real py-spy (figures printed only, never timed asserts)."""

import json
import time

import httpx
import numpy as np
import pytest

from model.world.camera import CAMERAS
from service import floors
from service.bench import camera_frames
from service.decode import Opened
from service.profile import main
from service.sampling import NATIVE, OTHER, charge, read_raw, stage_of

ORT = "run (onnxruntime/capi/onnxruntime_inference_collection.py:266)"
POOL = "_worker (concurrent/futures/thread.py:83);run (concurrent/futures/thread.py:58)"


def test_a_stack_is_charged_to_its_innermost_stage():
    assert stage_of(f"{POOL};_run_batch (service/batcher.py:160);run_feed (service/models.py:120);{ORT}"
                    .split(";")) == "inference (ORT)"  # fmt: skip
    decode = f"{POOL};_timed (service/planning.py:120);decode_opened (service/planning.py:93)"
    assert stage_of(f"{decode};decode (service/decode.py:80)".split(";")) == "decode (JPEG)"
    resize = f"{decode};decode (service/decode.py:88);resize (PIL/Image.py:2300)"
    assert stage_of(resize.split(";")) == "resize"
    form = "run (uvicorn/protocols/http/httptools_impl.py:409);post_plan (service/routers/plan.py:63)"
    assert stage_of(f"{form};read_multipart (service/routers/forms.py:30);form (starlette/requests.py:260)"
                    .split(";")) == "multipart"  # fmt: skip
    assert stage_of(form.split(";")) == "HTTP + framework"
    assert stage_of(["<module> (somewhere_else.py:1)"]) == OTHER


def test_raw_samples_are_summed_per_thread_and_stage():
    raw = (f"thread (11): decode_0;{POOL};decode (service/decode.py:80) 3\n"
           f"thread (12): inference_0;{POOL};{ORT} 7\nnot a stack line\n"
           f"thread (12): inference_0;{POOL};{ORT} 2\nthread (11): decode_0;{POOL} 1\n")  # fmt: skip
    threads = read_raw(raw)
    assert set(threads) == {11, 12} and threads[11].name == "decode_0"
    assert threads[12].stages == {"inference (ORT)": 9}
    assert threads[11].stages == {"decode (JPEG)": 3, OTHER: 1}
    assert threads[12].leaves["inference (ORT)", ORT] == 9


def test_each_threads_cpu_is_split_by_its_samples_and_unsampled_threads_are_native():
    decode = "decode (service/decode.py:80)"
    threads = read_raw(f"thread (11): decode_0;{POOL};{decode} 3\nthread (11): decode_0;{POOL} 1\n"
                       f"thread (12): inference_0;{POOL};{ORT} 9\n")  # fmt: skip
    got = charge({11: 8.0, 12: 5.0, 13: 4.0}, threads)  # 13: a thread with no Python frames
    assert got["stages_ms"] == {"decode (JPEG)": 6.0, OTHER: 2.0, "inference (ORT)": 5.0, NATIVE: 4.0}
    assert got["threads_ms"] == {"decode": 8.0, "inference": 5.0, NATIVE: 4.0}
    assert got["top_frames"][0] == {"stage": "decode (JPEG)", "frame": decode, "ms": 6.0}
    assert got["thread_frames"]["inference"][0]["ms"] == 5.0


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
                time.sleep(0.05)
        assert r.status_code == 200 and r.content == floors.ECHO_BODY
    finally:
        server.should_exit = True
        thread.join(10)


def py_spy_attaches() -> str | None:
    """None if py-spy can read a process here, else why not (it needs ptrace: a container without
    CAP_SYS_PTRACE, or kernel.yama.ptrace_scope 3, refuses it)."""
    import subprocess
    import sys
    from pathlib import Path

    spy = Path(sys.executable).with_name("py-spy")
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        time.sleep(0.5)
        cmd = [str(spy), "dump", "--pid", str(child.pid)]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
        return None if r.returncode == 0 else (r.stderr or r.stdout).strip()[-300:]
    finally:
        child.kill()
        child.wait()


@pytest.mark.parametrize("clients", [1, 3])
def test_profile_runs_against_a_real_server_sampled_by_py_spy(model_repo, tmp_path, capsys, clients):
    """One client (the bars' conditions), and three whose requests overlap (the server under load)."""
    why = py_spy_attaches()
    if why is not None:  # the host forbids ptrace: nothing here can sample a process from outside
        pytest.skip(f"py-spy cannot attach on this host: {why}")
    out = tmp_path / "profile.json"
    assert main(["--model_dir", str(model_repo), "--model", "tiny", "--runs", "20", "--threads", "1",
                 "--clients", str(clients), "--json", str(out)]) == 0  # fmt: skip
    got = json.loads(out.read_text())
    served, stages = got["served"], got["served"]["stages_ms"]
    assert served["cpu_ms"] > 0 and served["p50_ms"] > 0 and served["server_ms"]["inference_ms"] > 0
    assert stages["decode (JPEG)"] > 0  # six 1600x900 JPEGs: the sampler cannot miss them
    # every thread's CPU is charged somewhere: the stages add up to the threads, and both to the
    # process's CPU (threads that ended mid-run aside, which a warm server has none of)
    assert abs(sum(stages.values()) - sum(served["threads_ms"].values())) < 1e-6
    assert abs(sum(stages.values()) - served["cpu_ms"]) <= 0.1 * served["cpu_ms"] + 1.0
    assert "MainThread" in served["threads_ms"] and served["thread_frames"]["MainThread"]
    assert all(f["cpu_ms"] > 0 and f["wall_ms"] > 0 for f in got["floors"].values())
    assert got["echo"]["p50_ms"] > 0 and got["ort_in_rhythm_ms"] > 0
    # the bars' run: unsampled, with the JPEG and ORT floors timed between its requests
    plain = got["plain"]
    assert plain["p50_ms"] > 0 and plain["server_ms"]["inference_ms"] > 0
    assert set(plain["between_ms"]) == {"decode (JPEG)", "inference (ORT)"}
    assert all(v > 0 for v in plain["between_ms"].values())
    assert served["top_frames"] and all(t["stage"] in stages for t in served["top_frames"])
    printed = capsys.readouterr().out
    assert "| decode (JPEG) |" in printed and "bar: /plan p50" in printed
    if clients > 1:  # every request answered, at a rate the report states
        assert served["rate"] > 0 and f"{clients} client(s): under load" in printed


def test_refuses_a_repository_without_the_model(tmp_path, capsys):
    assert main(["--model_dir", str(tmp_path)]) == 2
    assert "run python -m export" in capsys.readouterr().err


def test_refuses_a_frames_folder_without_the_six_cameras(tmp_path, capsys):
    (tmp_path / "meta.json").write_text('{"command": "left"}')
    assert main(["--model_dir", "artifacts", "--frames", str(tmp_path)]) == 2
    assert "CAM_FRONT.jpg" in capsys.readouterr().err


def test_the_load_clients_fail_rather_than_wait_when_the_server_is_not_there():
    """A client whose first request fails still reaches the start line, so the run raises."""
    import os

    import httpx

    from service.profile import load_loop
    from tests.service.conftest import free_port

    with pytest.raises(httpx.ConnectError):
        load_loop(f"http://127.0.0.1:{free_port()}", "/plan", b"x", "text/plain", 6, os.getpid(), 3)
