"""Each stage of one ``/plan`` request measured alone, with nothing around it: the floors that
``python -m service.profile`` sets the server's own stages beside.

- the HTTP floor: ``echo``, a bare ASGI app that reads the whole body and answers a fixed JSON of
  a plan's size, run under the same uvicorn (uvloop, httptools) as ``dima-serve``;
- the multipart floor: ``service.multipart`` (what ``/plan`` uses) on the very same body;
- the JPEG floor: libjpeg-turbo's entropy decoding at the DCT scale the server uses, no resize;
- the resize floor: the scaled frames resized to the model's input;
- the ORT floor: ``session.run`` on the decoded feed, with the server's session options;
- the response floor: building the ``PlanResponse`` and encoding it as JSON.
"""

from __future__ import annotations

import secrets
import time
from collections.abc import Callable

import numpy as np

from service import multipart
from service.decode import Opened

ECHO_BODY = b'{"echo": "' + b"0" * 1400 + b'"}'  # about a plan without agents or map


async def echo(scope, receive, send) -> None:
    """A bare ASGI app: drain the request body, answer ``ECHO_BODY``. Run it as
    ``uvicorn service.floors:echo``; no framework, routing or validation in the way."""
    if scope["type"] == "lifespan":
        while True:
            kind = (await receive())["type"]  # lifespan.startup, then lifespan.shutdown
            await send({"type": f"{kind}.complete"})
            if kind == "lifespan.shutdown":
                return
    more = True
    while more:
        message = await receive()
        more = message.get("more_body", False)
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(ECHO_BODY)).encode())]
    await send({"type": "http.response.start", "status": 200, "headers": headers})
    await send({"type": "http.response.body", "body": ECHO_BODY})


def multipart_body(frames: dict[str, bytes], meta_json: str) -> tuple[bytes, str]:
    """A ``/plan`` body: one part per camera (named by camera), then ``meta``. -> (body, content type)."""
    boundary = secrets.token_hex(16)
    out = []
    for cam, data in frames.items():
        kind = "image/jpeg" if data.startswith(b"\xff\xd8") else "image/png"
        out.append(f'--{boundary}\r\nContent-Disposition: form-data; name="{cam}"; filename="{cam}"\r\n'
                   f"Content-Type: {kind}\r\n\r\n".encode() + data + b"\r\n")  # fmt: skip
    out.append(f'--{boundary}\r\nContent-Disposition: form-data; name="meta"\r\nContent-Type: '
               f"application/json\r\n\r\n{meta_json}\r\n--{boundary}--\r\n".encode())  # fmt: skip
    return b"".join(out), f"multipart/form-data; boundary={boundary}"


def timed(fn: Callable[[], object], runs: int, warmup: int = 3) -> list[float]:
    """Seconds per call of ``fn``, after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return times


def multipart_parser(body: bytes, content_type: str) -> Callable[[], dict[str, bytes]]:
    """A call that splits ``body`` into its parts as ``/plan`` does (part name -> bytes)."""
    return lambda: {p.name: p.data for p in multipart.parse(body, content_type)}


def jpeg_scaled(frames: list[bytes], size: tuple[int, int]) -> list[np.ndarray]:
    """The JPEG floor: each frame entropy-decoded at libjpeg's largest DCT scale (1/2, 1/4, 1/8)
    that still covers ``size`` = (H, W), by simplejpeg, with nothing else (no resize, no checks)."""
    import simplejpeg

    h, w = size
    return [simplejpeg.decode_jpeg(f, colorspace="RGB", min_height=h, min_width=w) for f in frames]


def resize_only(scaled: list[np.ndarray], size: tuple[int, int]) -> Callable[[], list[np.ndarray]]:
    """A call that resizes already-decoded frames to ``size`` = (H, W), as the server's decode does."""
    from PIL import Image

    images = [Image.fromarray(a) for a in scaled]
    h, w = size
    bilinear = Image.Resampling.BILINEAR
    return lambda: [np.asarray(i.resize((w, h), bilinear, reducing_gap=None)) for i in images]


def server_decode(frames: list[bytes], size: tuple[int, int]) -> list[np.ndarray]:
    """The server's own per-frame path (header checks, scaled decode, resize), for comparison."""
    return [Opened(f).decode(size) for f in frames]
