"""``python -m loadtest fuzz [--examples N] [--seed S] [--url URL]``: no input may reach a 5xx.

Two parts against a live dima-serve (started here unless ``--url``):
- schemathesis (property-based, from the service's own OpenAPI, request bodies included) on every
  operation, ``--examples`` cases each, seeded;
- a corpus of hand-made requests that once broke the service or might (``CORPUS``): made-up paths
  and models, V2 commands out of range, odd header lengths, non-finite tensors, frames declaring
  huge sizes, truncated and mislabelled bodies.
The server's own ``dima_request_duration_seconds`` counts every answer by code (probes aside), so
the figures printed are what the server answered, whoever sent it. Exit 1 on any 5xx.
"""

from __future__ import annotations

import importlib.util
import io
import json
import re
import subprocess
import sys
from collections import Counter
from collections.abc import Callable

import httpx
import numpy as np
from PIL import Image

from loadtest.server import launch
from loadtest.v2 import binary_request

COUNT = re.compile(r"^dima_request_duration_seconds_count\{([^}]*)\} (\S+)$", re.MULTILINE)
CAMERAS = ("CAM_FRONT", "CAM_FRONT_RIGHT", "CAM_FRONT_LEFT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")


def answered(url: str) -> Counter:
    """Requests the server has answered, by status code (from its /metrics)."""
    codes: Counter = Counter()
    for labels, value in COUNT.findall(httpx.get(f"{url}/metrics", timeout=30, trust_env=False).text):
        code = dict(re.findall(r'(\w+)="([^"]*)"', labels)).get("code", "?")
        codes[code] += int(float(value))
    return codes


def _png(w: int, h: int) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (w, h)).save(buf, "PNG")
    return buf.getvalue()


def corpus(url: str) -> list[tuple[str, Callable[[httpx.Client], httpx.Response]]]:
    """(name, send) pairs: each sends one hand-made request."""
    meta = json.dumps({"command": "straight"})
    big = _png(8000, 4800)

    def v2(command: int, header: str | None = None, fill: float = 0.0):
        """A one-row binary V2 request for the served tiny graph: ``command`` and ``fill`` in the
        float inputs, ``header`` in place of the true header length."""

        def value(name: str, shape: list[int], dtype) -> np.ndarray:
            return np.full(shape, command if name == "command" else fill if dtype is np.float32 else 0, dtype)

        path, body, hdr = binary_request(url, "tiny", 1, value)
        if header is not None:
            hdr = {"Inference-Header-Content-Length": header.encode()}  # "²" goes as UTF-8 bytes
        return lambda c: c.post(path, content=body, headers=hdr)

    def files(frames: dict[str, bytes], meta_part: str = meta):
        parts = [(c, (f"{c}.png", b, "image/png")) for c, b in frames.items()]
        return parts + [("meta", ("meta.json", meta_part, "application/json"))]

    cases = [(f"path {i}", lambda c, i=i: c.get(f"/made/up/{i}")) for i in range(20)]
    cases += [(f"model {m}", lambda c, m=m: c.post(f"/plan?model={m}", files=files({})))
              for m in ("nope", "../tiny", "%00", "tiny " * 50)]  # fmt: skip
    cases += [(f"v2 command {k}", v2(k)) for k in (3, 7, -1, -4, 2**40)]
    cases += [(f"v2 header {h!r}", v2(0, h)) for h in ("²", "-1", "1e3", "99999999999999", "")]
    cases += [("v2 nan", v2(0, fill=float("nan"))), ("v2 inf", v2(0, fill=float("inf")))]
    cases += [
        ("v2 not json", lambda c: c.post("/v2/models/tiny/infer", content=b"{nope")),
        ("v2 json data short", lambda c: c.post("/v2/models/tiny/infer", json={"inputs": [
            {"name": "command", "shape": [4], "datatype": "INT64", "data": [1]}]})),  # fmt: skip
        ("plan 8000x4800 pngs", lambda c: c.post("/plan", files=files(dict.fromkeys(CAMERAS, big)))),
        ("plan empty parts", lambda c: c.post("/plan", files=files(dict.fromkeys(CAMERAS, b"")))),
        ("plan not images", lambda c: c.post("/plan", files=files(dict.fromkeys(CAMERAS, b"GIF89a")))),
        ("plan meta not json", lambda c: c.post("/plan", files=files({}, "{"))),
        ("plan meta nan", lambda c: c.post("/plan", files=files({}, '{"command":"left","timestamp":NaN}'))),
        ("plan bad base64", lambda c: c.post("/plan", json={"command": "left", "images": {"CAM_BACK": "@"}})),
        ("plan text body", lambda c: c.post("/plan", content=b"hi", headers={"content-type": "text/plain"})),
        ("plan cut multipart", lambda c: c.post("/plan", content=b"--x\r\nContent-Disposition: form-data",
                                                headers={"content-type": "multipart/form-data; boundary=x"})),
        ("plan dual", lambda c: c.post("/plan?mode=dual", files=files({}))),
        ("plan mode bogus", lambda c: c.post("/plan?mode=bogus", files=files({}))),
        ("v2 config nope", lambda c: c.get("/v2/models/nope/config")),
        ("delete plan", lambda c: c.delete("/plan")),
    ]  # fmt: skip
    return cases


def run_corpus(url: str) -> Counter:
    codes: Counter = Counter()
    with httpx.Client(base_url=url, timeout=60, trust_env=False) as client:
        for name, send in corpus(url):
            r = send(client)
            codes[str(r.status_code)] += 1
            if r.status_code >= 500:
                print(f"  corpus {name}: {r.status_code} {r.text[:200]}", file=sys.stderr)
    return codes


def run_schemathesis(url: str, examples: int, seed: int, workers: int) -> int:
    if importlib.util.find_spec("schemathesis") is None:
        raise RuntimeError("schemathesis is not installed (pip install -e '.[loadtest]')")
    argv = [sys.executable, "-m", "schemathesis.cli", "run", f"{url}/openapi.json",
            "--checks", "not_a_server_error", "--max-examples", str(examples), "--seed", str(seed),
            "--workers", str(workers), "--suppress-health-check", "all", "--request-timeout", "60",
            "--no-color", "--generation-database", "none"]  # fmt: skip
    return subprocess.run(argv).returncode


def add_parser(sub) -> None:
    f = sub.add_parser("fuzz", help="schemathesis and a corpus of bad requests: no 5xx", description=__doc__)
    f.add_argument("--examples", type=int, default=1500, help="schemathesis cases per operation")
    f.add_argument("--seed", type=int, default=0)
    f.add_argument("--workers", type=int, default=2, help="schemathesis's concurrent clients")
    f.add_argument("--url", help="an already running service; default: start one here")
    f.add_argument("--model-dir", default="artifacts", help="for the service started here")
    f.add_argument("--models", default="tiny,base", help="the planners it serves, comma-separated")
    f.add_argument("--ask-model", help="also serve this MLLM (--ask true): /ask and the chat API fuzzed too")


def main(args) -> int:
    proc = None
    if args.url is None:
        from pathlib import Path

        mllm = getattr(args, "ask_model", None)
        ask = [] if mllm is None else ["--ask", "true", "--ask_model", mllm]
        models = getattr(args, "models", "tiny,base").split(",")
        proc, url = launch(Path(args.model_dir), models, 1, extra=ask)
    else:
        url = args.url.rstrip("/")
    try:
        before = answered(url)
        st = run_schemathesis(url, args.examples, args.seed, args.workers)
        mid = answered(url)
        corpus_codes = run_corpus(url)
        after = answered(url)
    finally:
        if proc is not None:
            proc.terminate()
            proc.wait(30)
    fuzzed, total = mid - before, after - before
    fives = sum(n for code, n in total.items() if code.startswith("5"))
    print(f"schemathesis: {sum(fuzzed.values())} requests answered, by code {dict(sorted(fuzzed.items()))}")
    print(f"corpus: {sum(corpus_codes.values())} requests, by code {dict(sorted(corpus_codes.items()))}")
    print(f"all: {sum(total.values())} requests, {fives} answered 5xx (schemathesis exit {st})")
    return 1 if fives or st != 0 else 0
