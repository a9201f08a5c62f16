"""Before a body is read: the API key is checked and the uploads in progress are capped, so
neither unauthenticated clients nor a flood of slow uploads can hold the server's memory."""

import socket
import time

import httpx

from service.settings import Settings

from .conftest import Server


def _stalled_upload(url: str, path: str, length: int, key: str | None = None) -> socket.socket:
    """Headers promising ``length`` bytes, then 10 of them, then silence."""
    host, port = url.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)))
    auth = f"Authorization: Bearer {key}\r\n" if key else ""
    head = f"POST {path} HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\n{auth}"
    head += f"Content-Length: {length}\r\n\r\n"
    sock.sendall(head.encode() + b"0123456789")
    return sock


def _answer(sock: socket.socket, timeout: float = 5.0) -> bytes:
    sock.settimeout(timeout)
    return sock.recv(65536)


def test_key_is_checked_before_the_body_and_uploads_are_capped(model_repo):
    settings = Settings(model_dir=model_repo, models=["tiny"], ort_threads=1, warmup_runs=0,
                        api_key="k3y", max_uploads=2)  # fmt: skip
    with Server(settings) as s:
        # 100 MB promised, 10 bytes sent, no key: answered at once, the body never waited for
        t0 = time.monotonic()
        sock = _stalled_upload(s.url, "/plan", 100_000_000)
        reply = _answer(sock)
        assert reply.startswith(b"HTTP/1.1 401") and b"missing_api_key" in reply
        assert time.monotonic() - t0 < 3.0
        sock.close()
        # two authenticated uploads stall mid-body: a third is refused at once with 503 and Retry-After
        stalled = [_stalled_upload(s.url, "/plan", 5_000, key="k3y") for _ in range(2)]
        time.sleep(0.5)
        r = httpx.post(f"{s.url}/plan", json={}, headers={"Authorization": "Bearer k3y"}, timeout=5)
        assert r.status_code == 503 and r.json()["reason"] == "busy" and r.headers["retry-after"] == "1"
        assert httpx.get(f"{s.url}/healthz").status_code == 200  # probes are not uploads
        for sock in stalled:
            sock.close()
        time.sleep(0.5)
        r = httpx.post(f"{s.url}/plan", json={}, headers={"Authorization": "Bearer k3y"}, timeout=5)
        assert r.status_code == 422, r.text  # admitted again (and refused for what it is: no frames)
        metrics = httpx.get(f"{s.url}/metrics").text
        assert 'dima_request_failures_total{endpoint="/plan",reason="busy"} 1.0' in metrics
