"""dima-serve as a process the load test starts and talks to over HTTP only (DESIGN §2): the
command line it runs, readiness by ``/readyz``, and the settings in force read back from the
server's own ``dima_settings_info`` metric rather than guessed from defaults."""

from __future__ import annotations

import json
import os
import re
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import httpx

INFO = re.compile(r"^dima_settings_info\{(?P<labels>[^}]*)\} 1(\.0)?$", re.MULTILINE)


def unused_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def launch(
    model_dir: Path,
    models: list[str],
    threads: int,
    ready_s: float = 120.0,
    extra: Sequence[str] = (),
    cpus: set[int] | None = None,
) -> tuple[subprocess.Popen, str]:
    """Start ``python -m service`` on a free loopback port (``extra``: more of its flags; ``cpus``:
    the cores it may run on, as a pod's CPU limit confines it); return it once ``/readyz`` says 200."""
    port = unused_port()
    argv = [sys.executable, "-m", "service", "--port", str(port), "--model_dir", str(model_dir),
            "--models", json.dumps(models), "--ort_threads", str(threads), *extra]  # fmt: skip
    # set in the child before exec, so every thread the server starts inherits it (affinity is per thread)
    pin = None if cpus is None else (lambda: os.sched_setaffinity(0, cpus))
    proc = subprocess.Popen(
        argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, preexec_fn=pin
    )
    base = f"http://127.0.0.1:{port}"
    give_up = time.monotonic() + ready_s
    with httpx.Client(base_url=base, timeout=1, trust_env=False) as client:
        while proc.poll() is None and time.monotonic() < give_up:
            try:
                if client.get("/readyz").status_code == 200:
                    return proc, base
            except httpx.TransportError:
                pass
            time.sleep(0.2)
    if proc.poll() is not None:
        raise RuntimeError(f"dima-serve exited: {proc.stderr.read()[-2000:]}")
    proc.kill()
    raise RuntimeError(f"dima-serve did not become ready in {ready_s:.0f} s")


def served_settings(url: str) -> dict[str, float] | None:
    """The settings the server reports on /metrics (None if it does not say)."""
    text = httpx.get(f"{url}/metrics", timeout=10, trust_env=False).text
    m = INFO.search(text)
    if m is None:
        return None
    pairs = re.findall(r'(\w+)="([^"]*)"', m.group("labels"))
    return {k: int(float(v)) if float(v).is_integer() else float(v) for k, v in pairs}
