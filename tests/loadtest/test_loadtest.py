"""The load test end to end (``compare --smoke`` against a real dima-serve), its open-loop latency
accounting against a deliberately slow server, the frames it sends, and its refusals."""

import csv
import json
import math
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, HTTPServer

import httpx
import pytest
from PIL import Image

from loadtest.__main__ import main
from loadtest.frames import KEYFRAMES, Bodies, camera_frames, load_keyframes, model_frames
from loadtest.openloop import NOT_FINISHED, run_open_loop, schedule
from loadtest.server import unused_port as free_port
from loadtest.stats import summarize
from model.world.camera import CAMERAS
from service.settings import Settings
from tests.loadtest.conftest import FRAME_SIZE, smoke_compare
from tests.service.conftest import Server


@pytest.fixture(scope="module")
def smoke(model_repo, frame_cache, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    smoke_compare("tiny,base", model_repo, frame_cache, out)
    return out


def test_smoke_writes_a_report_of_both_models(smoke):
    results = json.loads((smoke / "results.json").read_text())
    assert list(results["models"]) == ["tiny", "base"]
    for name, m in results["models"].items():
        kinds = [(r["kind"], r["users"]) for r in m["runs"]]
        assert kinds == [("closed", 1), ("closed", 2), ("open", None)], name
        for r in m["runs"]:
            lat = r["latency_ms"]
            assert r["ok"] > 0 and r["fps"] > 0 and r["errors"] == {}, (name, r)
            assert all(math.isfinite(lat[q]) for q in ("p50", "p90", "p99", "max"))
            assert 0 < lat["p50"] <= lat["p90"] <= lat["p99"] <= lat["max"]
            s = r["server"]
            assert s["decode_ms"] > 0 and s["inference_ms"] > 0 and s["mean_batch"] >= 1
            assert s["plans"] >= r["ok"]  # a closed run's last requests may finish after Locust stops
            assert r["cpu"]["client_cpu_pct"] > 0
        closed = [r for r in m["runs"] if r["kind"] == "closed"]
        if m["card"]["temporal"]:  # each vehicle keeps its stream: every later keyframe fused the last
            assert all(r["prev_fused"] == 1.0 and r["prev_fused_on_first"] == 0 for r in closed)
        open_run = m["runs"][-1]
        assert open_run["server"]["plans"] == open_run["ok"]  # drained: the server saw just these
        assert math.isclose(open_run["offered_rps"], 0.7 * max(r["fps"] for r in closed))
    assert results["comparison"]["base_over_tiny_p50"] > 0
    assert results["machine"]["packages"]["locust"] and results["server"]["settings"]["ort_threads"] == 1
    assert "locust" not in sys.modules  # gevent never patched this process


def test_smoke_report_and_plots(smoke):
    report = (smoke / "report.md").read_text()
    for text in ("| tiny | 1 user(s) |", "| base | 2 user(s) |", "| tiny | open ", "Base/Tiny =", "3.77",
                 "onnxruntime", "Tiny/Base throughput", "![latency over time](timeline.png)"):  # fmt: skip
        assert text in report, text
    for png in ("latency.png", "timeline.png"):
        with Image.open(smoke / png) as img:
            assert img.format == "PNG" and img.width >= 600 and img.height >= 300


def test_open_loop_latency_holds_the_service_time(smoke):
    with (smoke / "requests.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r["run"].startswith("open")]
    assert rows and all(r["status"] == "200" for r in rows)
    for r in rows:
        assert float(r["latency_ms"]) >= float(r["server_total_ms"])


class _Slow(BaseHTTPRequestHandler):
    """One request at a time (HTTPServer has a single thread), each taking DELAY_S."""

    DELAY_S = 0.1

    def do_POST(self):
        self.rfile.read(int(self.headers["content-length"]))
        time.sleep(self.DELAY_S)
        body = json.dumps({"used_previous_frame": False, "batch_size": 1, "timing": {"total_ms": 100.0}})
        self.send_response(200)
        self.send_header("content-type", "application/json")
        self.send_header("content-length", str(len(body)))
        self.end_headers()
        self.wfile.write(body.encode())

    def log_message(self, *args):
        pass


class _Quiet(HTTPServer):
    def handle_error(self, request, client_address):
        pass  # a client that gave up on a request closed its connection: expected here


@pytest.fixture
def slow_server():
    server = _Quiet(("127.0.0.1", 0), _Slow)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}"
    server.shutdown()
    server.server_close()


def _make(i):
    return "/plan", b"x" * 100, {"content-type": "application/octet-stream"}, i % KEYFRAMES


def test_open_loop_counts_the_wait_to_be_sent(slow_server):
    # 20 req/s into a server that does 10/s, one connection: request i waits ~0.05 s x i to be sent
    run = run_open_loop(slow_server, _make, rate=20, duration_s=0.5, max_in_flight=1)
    assert [r[2] for r in run.rows] == [200] * 10
    for _due, latency, *_, lag in run.rows:
        assert latency >= _Slow.DELAY_S + lag - 1e-3  # waited to be sent, then served
    service = [r[1] - r[7] for r in run.rows]  # what a closed-loop client would have measured
    assert max(service) < 0.25 and run.rows[-1][1] > 0.4 and run.rows[-1][7] > 0.3
    s = summarize(run.rows, run.end - run.start, offered_rps=20)
    assert s["latency_ms"]["max"] > 400 and s["fps"] < 12


def test_open_loop_counts_requests_left_unanswered(slow_server):
    run = run_open_loop(slow_server, _make, rate=20, duration_s=0.25, max_in_flight=1, drain_s=0.15)
    statuses = [r[2] for r in run.rows]
    assert len(statuses) == 5 and NOT_FINISHED in statuses and 200 in statuses
    assert summarize(run.rows, run.end - run.start)["errors"]["unfinished"] == statuses.count(NOT_FINISHED)


def test_schedule_is_a_constant_rate_and_bounded():
    assert schedule(4, 1.0, 100) == [0, 0.25, 0.5, 0.75]
    assert len(schedule(1000, 60, max_requests=50)) == 50
    with pytest.raises(ValueError):
        schedule(0, 1, 10)


def test_model_size_frames_are_planned_in_stream_order(model_repo, frame_cache):
    cams = camera_frames("val", 0, FRAME_SIZE, root=frame_cache)
    folder = model_frames(cams, (32, 48))
    assert model_frames(cams, (32, 48)) == folder  # cached, not rebuilt
    frames = load_keyframes(folder)
    assert len(frames) == KEYFRAMES and list(frames[0].images) == list(CAMERAS)
    with Image.open(folder / "frame0" / "CAM_FRONT.png") as img:
        assert img.size == (48, 32)
    bodies = Bodies(frames)
    settings = Settings(model_dir=model_repo, models=["tiny"], ort_threads=1, warmup_runs=0)
    with Server(settings) as s, httpx.Client(base_url=s.url, timeout=30) as client:
        used = []
        for k in range(3):
            r = client.post("/plan?model=tiny", content=bodies.body(k, "car-1"),
                            headers={"content-type": bodies.content_type})  # fmt: skip
            assert r.status_code == 200, r.text
            used.append(r.json()["used_previous_frame"])
    assert used == [False, True, True]


@pytest.mark.parametrize("flags, message", [
    (["--users", "0"], "between 1 and 1000"),
    (["--users", "1,two"], "--users takes"),
    (["--duration", "soon"], "duration must look like"),
    (["--url", "http://192.0.2.1:8000"], "not a loopback address"),
])  # fmt: skip
def test_bad_flags_exit_2_with_a_message(flags, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["compare", "--out", str(tmp_path), *flags])
    assert exc.value.code == 2 and message in capsys.readouterr().err


def test_unknown_model_is_refused(model_repo, tmp_path, capsys):
    assert (
        main(["compare", "--models", "tiny,huge", "--model-dir", str(model_repo), "--out", str(tmp_path)])
        == 2
    )
    assert "unknown model(s) huge" in capsys.readouterr().err


def test_unreachable_url_is_refused(tmp_path, capsys):
    url = f"http://127.0.0.1:{free_port()}"  # nothing listens there
    assert main(["compare", "--url", url, "--out", str(tmp_path)]) == 2
    assert f"cannot reach {url}" in capsys.readouterr().err


def test_loadtest_imports_no_service_module():
    """DESIGN §2: the load test talks to the service over HTTP only (it may start it as a process)."""
    import ast
    from pathlib import Path

    for path in Path(__file__).resolve().parents[2].joinpath("loadtest").glob("*.py"):
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else []
            if isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            assert not any(n == "service" or n.startswith("service.") for n in names), (path.name, names)
