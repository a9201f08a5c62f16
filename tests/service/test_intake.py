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


def test_a_large_refused_body_is_answered_at_once_and_then_read_slowly(model_repo):
    settings = Settings(model_dir=model_repo, models=["tiny"], ort_threads=1, warmup_runs=0,
                        api_key="k3y", discard_mb_s=6.0)  # fmt: skip
    size = 24 * 2**20  # over discard.LARGE; at 6 MiB/s its drain takes seconds, past any socket buffers
    with Server(settings) as s:
        host, port = s.url.removeprefix("http://").split(":")
        sock = socket.create_connection((host, int(port)))
        sock.sendall(f"POST /plan HTTP/1.1\r\nHost: x\r\nContent-Length: {size}\r\n\r\n".encode())
        reply = _answer(sock)  # before a byte of the body: the refusal is out whole
        assert reply.startswith(b"HTTP/1.1 401") and b"missing_api_key" in reply
        t0 = time.monotonic()
        sock.sendall(b"0" * size)  # the client sends all of it, as most do; the server takes it slowly
        took = time.monotonic() - t0
        assert took > 1.5, took  # unpaced, loopback takes 24 MiB in well under a second
        # the connection is still good: the next request on it is answered
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: x\r\n\r\n")
        assert _answer(sock).startswith(b"HTTP/1.1 200")
        sock.close()
        # the server counts the refusal as answered when its bytes went out, not after the drain
        metrics = httpx.get(f"{s.url}/metrics").text
        line = next(ln for ln in metrics.splitlines()
                    if ln.startswith("dima_request_duration_seconds_sum") and 'code="401"' in ln)  # fmt: skip
        assert float(line.split()[-1]) < took / 2, line


def test_the_discard_budget_is_shared_and_books_ahead():
    from service.discard import Discard

    d = Discard(mb_s=2.0)
    first, second = d.wait_for(2**20), d.wait_for(2**20)  # 1 MiB each at 2 MiB/s, one after the other
    assert 0.45 < first <= 0.5 and 0.95 < second <= 1.0
