"""POST /ask on a real uvicorn server over the few-step MLLM (``mllm_repo``), with real JPEG
frames: answers whole and streamed, frame_ref, every kind of bad input (a 4xx with a JSON reason,
and the service keeps serving), its own admission, a client that leaves, and its metrics."""

import base64
import json
import shutil
import socket
import subprocess
import time

import httpx
import numpy as np
import pytest

from .conftest import multipart

QUESTION = "What is the class of <c1,CAM_FRONT,800.0,500.0>?"


def ask(url: str, frame: dict | None, meta: dict, **kw) -> httpx.Response:
    if frame is None:
        return httpx.post(f"{url}/ask", json=meta, timeout=30, **kw)
    return httpx.post(f"{url}/ask", **multipart(frame, meta), timeout=30, **kw)


def sse(text: str) -> list[tuple[str, str]]:
    """(event, data) of a server-sent event stream."""
    events = []
    for block in text.replace("\r\n", "\n").split("\n\n"):
        fields = dict(line.split(": ", 1) for line in block.splitlines() if ": " in line)
        if "data" in fields:
            events.append((fields.get("event", "message"), fields["data"]))
    return events


def test_ask_answers_with_usage_and_timing(ask_server, scene_jpegs):
    r = ask(ask_server.url, scene_jpegs[0], {"question": QUESTION, "max_new_tokens": 8})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["model"] == "mllm" and body["finish_reason"] in ("stop", "length")
    u = body["usage"]
    assert (
        0 <= u["completion_tokens"] <= 8 and u["total_tokens"] == u["prompt_tokens"] + u["completion_tokens"]
    )
    assert body["finish_reason"] == "stop" or u["completion_tokens"] == 8
    t = body["timing"]
    assert 0 < t["ttft_ms"] <= t["total_ms"] and t["decode_ms"] > 0 and t["scene_ms"] > 0
    again = ask(ask_server.url, scene_jpegs[0], {"question": QUESTION, "max_new_tokens": 8}).json()
    assert again["text"] == body["text"]  # greedy: the same frames, the same answer


def test_json_and_multipart_forms_agree(ask_server, scene_jpegs):
    images = {cam: base64.b64encode(data).decode() for cam, data in scene_jpegs[1].items()}
    as_json = ask(ask_server.url, None, {"question": QUESTION, "images": images, "max_new_tokens": 6}).json()
    as_form = ask(ask_server.url, scene_jpegs[1], {"question": QUESTION, "max_new_tokens": 6}).json()
    assert as_json["text"] == as_form["text"] and as_json["usage"] == as_form["usage"]


def test_a_streamed_answer_is_its_pieces(ask_server, scene_jpegs):
    meta = {"question": QUESTION, "max_new_tokens": 12, "stream": True}
    r = ask(ask_server.url, scene_jpegs[2], meta)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
    events = sse(r.text)
    assert events[-1][0] == "done" and all(e == "token" for e, _ in events[:-1])
    done = json.loads(events[-1][1])
    assert "".join(json.loads(d)["text"] for _, d in events[:-1]) == done["text"]
    whole = ask(ask_server.url, scene_jpegs[2], meta | {"stream": False}).json()
    assert whole["text"] == done["text"] and whole["usage"] == done["usage"]


def test_frame_ref_asks_about_a_recent_plan(ask_server, scene_jpegs):
    plan = httpx.post(f"{ask_server.url}/plan", **multipart(scene_jpegs[3], {"command": "left"}), timeout=30)
    rid = plan.json()["request_id"]
    by_ref = ask(ask_server.url, None, {"question": QUESTION, "frame_ref": rid, "command": "left"})
    sent = ask(ask_server.url, scene_jpegs[3], {"question": QUESTION, "command": "left"})
    assert by_ref.status_code == 200 and by_ref.json()["frame_ref"] == rid
    assert by_ref.json()["text"] == sent.json()["text"] and by_ref.json()["timing"]["decode_ms"] < 1
    for frame in scene_jpegs[4:9]:  # the cache keeps 4: the first is gone after five more plans
        httpx.post(f"{ask_server.url}/plan", **multipart(frame, {"command": "left"}), timeout=30)
    gone = ask(ask_server.url, None, {"question": QUESTION, "frame_ref": rid})
    assert gone.status_code == 404 and gone.json()["reason"] == "unknown_frame_ref"


BAD = [
    ("no question", {"max_new_tokens": 4}, 422, "bad_meta"),
    ("empty question", {"question": "   "}, 422, "bad_question"),
    ("over-long question", {"question": "why? " * 100}, 422, "question_too_long"),
    ("max_new_tokens over the bound", {"question": QUESTION, "max_new_tokens": 49}, 422, "max_new_tokens"),
    ("unknown field", {"question": QUESTION, "beam_width": 4}, 422, "bad_meta"),
    ("bad temperature", {"question": QUESTION, "temperature": -1}, 422, "bad_meta"),
    ("too many stop strings", {"question": QUESTION, "stop": ["a", "b", "c", "d", "e"]}, 422, "bad_meta"),
    ("stop not strings", {"question": QUESTION, "stop": False}, 422, "bad_meta"),  # was a 500 (the fuzzer)
    ("stop list not strings", {"question": QUESTION, "stop": [1, 2]}, 422, "bad_meta"),
    ("frames and a frame_ref", {"question": QUESTION, "frame_ref": "abc"}, 422, "frames_or_frame_ref"),
]


@pytest.mark.parametrize(("case", "meta", "code", "reason"), BAD, ids=[b[0] for b in BAD])
def test_bad_input_gets_a_reason_and_the_service_keeps_serving(
    ask_server, scene_jpegs, case, meta, code, reason
):
    r = ask(ask_server.url, scene_jpegs[0], meta)
    assert r.status_code == code and r.json()["reason"] == reason, r.text
    assert ask(ask_server.url, scene_jpegs[0], {"question": QUESTION, "max_new_tokens": 2}).status_code == 200


def test_bad_frames_and_refs_get_a_reason(ask_server, scene_jpegs):
    broken = dict(scene_jpegs[0]) | {"CAM_BACK": b"\xff\xd8\xff not really a jpeg"}
    r = ask(ask_server.url, broken, {"question": QUESTION})
    assert r.status_code == 422 and r.json()["reason"] == "bad_image"
    five = {k: v for k, v in scene_jpegs[0].items() if k != "CAM_BACK"}
    assert ask(ask_server.url, five, {"question": QUESTION}).json()["reason"] == "missing_camera"
    for ref in ("nope", "x" * 65):
        r = ask(ask_server.url, None, {"question": QUESTION, "frame_ref": ref})
        assert r.status_code in (404, 422) and r.json()["reason"] in ("unknown_frame_ref", "bad_body")
    r = ask(ask_server.url, None, {"question": QUESTION})  # neither frames nor a frame_ref
    assert r.status_code == 422 and r.json()["reason"] == "frames_or_frame_ref"
    r = httpx.post(
        f"{ask_server.url}/ask", content=b"{not json", headers={"content-type": "application/json"}
    )
    assert r.status_code == 422 and r.json()["reason"] == "bad_body"


def test_a_full_queue_is_refused_at_once(ask_server, scene_jpegs):
    slots = ask_server.server.config.app.state.dima.ask.slots
    held, slots.inside = slots.inside, slots.capacity  # every slot taken, as by long answers
    try:
        r = ask(ask_server.url, scene_jpegs[0], {"question": QUESTION})
        assert r.status_code == 503 and r.json()["reason"] == "ask_queue_full" and "retry-after" in r.headers
        plan = httpx.post(
            f"{ask_server.url}/plan", **multipart(scene_jpegs[0], {"command": "left"}), timeout=30
        )
        assert plan.status_code == 200  # /plan has its own admission
    finally:
        slots.inside = held


@pytest.mark.parametrize("stream", [True, False])
def test_a_client_that_leaves_stops_its_generation(ask_server, scene_jpegs, stream):
    state = ask_server.server.config.app.state.dima
    rt = state.ask.runtime
    fast = rt.decode

    def slow(*args):  # the model slowed to 20 ms a token and never done, so the answer outlives the client
        time.sleep(0.02)
        logits, cache = fast(*args)
        return np.where(np.arange(logits.size) == rt.eos_id, -np.inf, logits), cache

    rt.decode = slow
    try:
        meta = {"question": QUESTION, "max_new_tokens": 48, "stream": stream}
        before = cancelled(ask_server.url)
        hang_up_after(
            ask_server.url, httpx.Request("POST", f"{ask_server.url}/ask", **multipart(scene_jpegs[0], meta))
        )
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and cancelled(ask_server.url) == before:
            time.sleep(0.05)
    finally:
        rt.decode = fast
    assert cancelled(ask_server.url) == before + 1
    assert state.ask.slots.inside == 0 and state.ask.slots.running == 0


def hang_up_after(url: str, request: httpx.Request, seconds: float = 0.3) -> None:
    """Send ``request`` on a socket of its own, wait, and close it unread: a client that leaves."""
    host, port = url.removeprefix("http://").split(":")
    body = request.read()
    head = f"{request.method} {request.url.raw_path.decode()} HTTP/1.1\r\n" + "".join(
        f"{k.decode()}: {v.decode()}\r\n" for k, v in request.headers.raw)  # fmt: skip
    with socket.create_connection((host, int(port))) as sock:
        sock.sendall(head.encode() + b"\r\n" + body)
        time.sleep(seconds)


def cancelled(url: str) -> float:
    """dima_ask_requests_finished_total{finish_reason="cancelled"} now."""
    lines = [x for x in metric_lines(url, "finished_total").splitlines() if 'finish_reason="cancelled"' in x]
    return float(lines[0].rsplit(" ", 1)[1]) if lines else 0.0


def metric_lines(url: str, name: str) -> str:
    text = httpx.get(f"{url}/metrics").text
    return "\n".join(line for line in text.splitlines() if line.startswith("dima_ask_") and name in line)


def test_metrics_are_the_llm_servers_and_lint(ask_server, scene_jpegs):
    ask(ask_server.url, scene_jpegs[0], {"question": QUESTION, "max_new_tokens": 8})
    text = httpx.get(f"{ask_server.url}/metrics").text
    for name in (
        "time_to_first_token_seconds_count",
        "e2e_request_latency_seconds_count",
        "prompt_tokens_total",
        "generation_tokens_total",
        "requests_running",
        "requests_waiting",
    ):
        assert f"dima_ask_{name}" in text, name
    assert 'dima_request_duration_seconds_count{code="200",endpoint="/ask",mode="",model="mllm"}' in text
    if shutil.which("promtool") is None:
        pytest.skip("promtool not installed (apt-get install prometheus)")
    check = subprocess.run(["promtool", "check", "metrics"], input=text, capture_output=True, text=True)
    assert check.returncode == 0, check.stdout + check.stderr


def test_v1_models_lists_the_mllm(ask_server):
    data = httpx.get(f"{ask_server.url}/v1/models").json()
    assert data["object"] == "list"
    cards = {m["id"]: m for m in data["data"]}
    assert cards["mllm"]["kind"] == "mllm" and cards["tiny"]["kind"] == "planner"
    assert cards["mllm"]["max_new_tokens"] == 48 and "/v1/chat/completions" in cards["mllm"]["endpoints"]


def test_without_the_mllm_ask_says_so(server, scene_jpegs):
    r = ask(server.url, scene_jpegs[0], {"question": QUESTION})
    assert r.status_code == 404 and r.json()["reason"] == "ask_disabled" and "--ask" in r.json()["detail"]
    chat = httpx.post(f"{server.url}/v1/chat/completions", json={"model": "x", "messages": []})
    assert chat.status_code == 404 and chat.json()["error"]["code"] == "ask_disabled"
