"""HAProxy in front of dima-serve replicas, as a fleet runs it: requests hashed on ``X-Stream-Id``
(consistent hashing, so a vehicle stays on the replica that holds its previous frame and only a
lost replica's streams move), replicas checked on ``/readyz`` (a draining one leaves within a
check), and a request a replica refused at its door replayed on another. ``python -m loadtest
fleet`` and the fleet test run it; ``deploy/k8s`` does the same with the ingress' hash."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

CHECK_MS = 50  # the health check's interval: a draining replica is out within about that
BUFSIZE = 262_144  # L7 retries replay only a request that fits one buffer (a 1600x900 rig needs ~1 MB)


def find(name: str) -> str | None:
    """A Debian tool's path: haproxy installs to /usr/sbin, which a user's PATH may lack."""
    return shutil.which(name) or shutil.which(name, path="/usr/sbin:/usr/local/sbin")


def config(port: int, stats_port: int, servers: dict[str, str], check_ms: int = CHECK_MS) -> str:
    """haproxy.cfg: the frontend on ``port``, CSV stats on ``stats_port`` (``/stats;csv``), and one
    backend server per ``{name: "host:port"}``."""
    lines = "\n".join(
        f"    server {name} {target} id {i}" for i, (name, target) in enumerate(servers.items(), 1)
    )
    return f"""\
global
    nbthread 1
    tune.bufsize {BUFSIZE}
    tune.maxrewrite 1024

defaults
    mode http
    timeout connect 1s
    timeout client 30s
    timeout server 30s
    timeout check 1s
    # A request that reaches a replica between its SIGTERM and the next health check gets 503
    # draining before its body is read, so replaying it elsewhere is safe; the same holds for the
    # other door refusals (queue_full, overloaded), which then move the stream (fresh plan there).
    # HAProxy replays only a request it holds whole, and the replica answers before reading the
    # body, so the body is buffered first (without it: no retry, the 503 goes out)
    option http-buffer-request
    retries 2
    retry-on conn-failure empty-response 503
    option redispatch 1

frontend fleet
    bind 127.0.0.1:{port}
    default_backend dima

backend dima
    balance hdr(X-Stream-Id)
    hash-type consistent
    option httpchk GET /readyz
    http-check expect status 200
    default-server check inter {check_ms}ms fall 1 rise 2
{lines}

frontend stats
    bind 127.0.0.1:{stats_port}
    stats enable
    stats uri /stats
"""


def start(binary: str, cfg: Path, log: Path) -> subprocess.Popen:
    """HAProxy in the foreground (``-db``), in a session of its own with no stdin: it pauses its
    listeners on a terminal's job-control signals."""
    with open(log, "w") as out:
        return subprocess.Popen([binary, "-db", "-f", str(cfg)], stdin=subprocess.DEVNULL, stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True)  # fmt: skip


def stats(text: str) -> dict[str, dict[str, str]]:
    """HAProxy's CSV stats of backend ``dima``: {server name or BACKEND: row}."""
    lines = text.splitlines()
    head = lines[0].lstrip("# ").split(",")
    rows = [dict(zip(head, line.split(","), strict=False)) for line in lines[1:] if line]
    return {r["svname"]: r for r in rows if r["pxname"] == "dima"}
