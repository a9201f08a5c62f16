"""SIGTERM on the real command (``python -m service`` in its own process): /readyz turns 503,
new work is refused, in-flight work finishes, and the process exits within its grace period even
with a client stalled mid-upload."""

import concurrent.futures
import json
import os
import signal
import socket
import subprocess
import sys
import time

import httpx

from tests.service.conftest import free_port, wait_for
from tests.service.test_intake import _stalled_upload
from tests.service.test_overload import binary_body, binary_infer, gauge

GRACE_S = 5.0


def test_sigterm_drains_in_flight_work_and_exits_within_the_grace(model_repo):
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    cmd = [sys.executable, "-m", "service", "--model_dir", str(model_repo), "--models", json.dumps(["tiny"]),
           "--port", str(port), "--ort_threads", "1", "--max_batch", "1", "--warmup_runs", "0",
           "--drain_grace_s", str(GRACE_S), "--deadline_ms", "60000"]  # fmt: skip
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=os.environ | {"OMP_NUM_THREADS": "1"}
    )
    try:
        assert wait_for(url)
        deadline = time.monotonic() + 60
        stalled = _stalled_upload(url, "/plan", 50_000)  # never finishes its body
        late, rest = _half_upload(url)  # admitted now, the rest of its body sent after the signal
        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            # 16 one-frame batches, in flight a while (the depth counts both partial uploads too)
            hog = pool.submit(binary_infer, url, 16)
            while gauge(url, 'dima_queue_depth{model="tiny"}') < 18 and time.monotonic() < deadline:
                time.sleep(0.002)
            proc.send_signal(signal.SIGTERM)
            t0 = time.monotonic()
            while httpx.get(f"{url}/readyz", timeout=2).status_code != 503:
                assert time.monotonic() - t0 < 5, "/readyz never turned 503"
            assert httpx.get(f"{url}/readyz").json()["draining"] is True
            r = httpx.post(f"{url}/plan", json={}, timeout=5)
            assert r.status_code == 503 and r.json()["reason"] == "draining"
            answer = hog.result(timeout=30)
            assert answer.status_code == 200, answer.text  # admitted before the signal: answered
            late.sendall(rest)
            reply = _reply(late)
            assert reply.startswith(b"HTTP/1.1 200"), reply[:300]  # its body came after: answered too
        proc.wait(timeout=GRACE_S + 10)  # the stalled upload does not hold the exit past the grace
        assert time.monotonic() - t0 < GRACE_S + 10
        stalled.close()
        assert proc.returncode in (0, -signal.SIGTERM), proc.stdout.read().decode()[-2000:]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def _half_upload(url: str) -> tuple[socket.socket, bytes]:
    """A one-frame binary V2 request with half its body sent, and the rest of it."""
    body, head = binary_body(1)
    host, port = url.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)))
    request = (f"POST /v2/models/tiny/infer HTTP/1.1\r\nHost: x\r\nContent-Length: {len(body)}\r\n"
               f"Inference-Header-Content-Length: {head}\r\n\r\n")  # fmt: skip
    sock.sendall(request.encode() + body[: len(body) // 2])
    return sock, body[len(body) // 2 :]


def _reply(sock: socket.socket, timeout: float = 30.0) -> bytes:
    """The response's status line and headers (at least), as they come."""
    sock.settimeout(timeout)
    reply = b""
    while b"\r\n\r\n" not in reply:
        chunk = sock.recv(65536)
        if not chunk:
            break
        reply += chunk
    return reply
