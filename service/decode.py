"""Camera frames in: JPEG or PNG bytes -> uint8 [H, W, 3] at the model's input size.

A camera-size JPEG (1600x900) is decoded by libjpeg-turbo with DCT-domain downscaling (the
largest 1/2, 1/4 or 1/8 scale that still covers the target), which costs a fraction of a full
decode followed by a resize. ``simplejpeg`` drives libjpeg-turbo for JPEG: the same scaled pixels
as PIL's draft mode (the same library underneath; equal to the last bit on the world's frames),
without PIL's image-object overhead, and it releases the GIL. A JPEG in a colour space it does
not convert (CMYK) and every PNG go through PIL. Sizes are checked from the header before any
pixel is decoded, so a decompression bomb is refused cheaply.
"""

from __future__ import annotations

import io
import math
import time
import warnings

import numpy as np
import simplejpeg
from PIL import Image

MAX_SIDE = 8192  # px: beyond any automotive camera
MAX_PIXELS = 40_000_000
# a header read on the event loop: libjpeg-turbo walks a JPEG's markers at ~5 ms a MB if a crafted
# file is all markers, so only frames up to a camera JPEG's size (130-250 KB) are read there
LOOP_HEADER_BYTES = 512 * 1024
_MAGIC = {b"\xff\xd8\xff": "JPEG", b"\x89PNG\r\n\x1a\n": "PNG"}
_TURBO_SPACES = ("YCbCr", "Gray")  # JPEG colour spaces libjpeg-turbo converts to RGB itself


class FrameError(ValueError):
    """A frame that cannot be used; the message says why (it goes back to the client)."""


class SlowHeader(Exception):
    """Reading the frame's header may take real work: PIL must read it (a PNG, a JPEG libjpeg-turbo
    does not convert), or the file is over ``LOOP_HEADER_BYTES``."""


def sniff(data: bytes | memoryview) -> str:
    head = bytes(data[:8])
    for magic, kind in _MAGIC.items():
        if head.startswith(magic):
            return kind
    raise FrameError("not a JPEG or PNG image")


class Opened:
    """A frame whose header is read and checked, not yet decoded."""

    def __init__(self, data: bytes | memoryview, slow_ok: bool = True):
        """``slow_ok=False``: raise SlowHeader rather than read a header that may take real work:
        one PIL must read, or one of a file over ``LOOP_HEADER_BYTES``. libjpeg-turbo reads a
        camera JPEG's in microseconds, so that much may run on the event loop; PIL reading a PNG's
        chunks (or a JPEG's markers, in Python) takes work a crafted file can make large."""
        self.kind, self.data = sniff(data), data
        if not slow_ok and len(data) > LOOP_HEADER_BYTES:
            raise SlowHeader
        self.img: Image.Image | None = None  # opened by PIL: a PNG, or a JPEG libjpeg-turbo won't convert
        space = None
        if self.kind == "JPEG":
            try:
                h, w, space, _ = simplejpeg.decode_jpeg_header(data)
            except ValueError as err:
                raise FrameError(f"corrupt JPEG image: {err}") from None
        if space not in _TURBO_SPACES:
            if not slow_ok:
                raise SlowHeader
            h, w = self._open_pil()
        if not (0 < w <= MAX_SIDE and 0 < h <= MAX_SIDE and w * h <= MAX_PIXELS):
            raise FrameError(_too_big(w, h))
        self.hw = (h, w)

    def _open_pil(self) -> tuple[int, int]:
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", Image.DecompressionBombWarning)
                self.img = Image.open(io.BytesIO(self.data))
                w, h = self.img.size
        except (Image.DecompressionBombError, Image.DecompressionBombWarning):
            raise FrameError(_too_big()) from None  # PIL refused it from the header alone
        except (OSError, SyntaxError, ValueError) as err:
            raise FrameError(f"corrupt {self.kind} image: {err}") from None
        return h, w

    def work_px(self, size: tuple[int, int]) -> int:
        """Pixels the decoder will produce for a target ``size`` = (H, W): all of a PNG's, a
        JPEG's after libjpeg's largest 1/2, 1/4 or 1/8 scale that still covers the target."""
        (h, w), (th, tw) = self.hw, size
        if self.kind != "JPEG":
            return h * w
        scale = next(s for s in (8, 4, 2, 1) if s == 1 or (w // s >= tw and h // s >= th))
        return -(-w // scale) * -(-h // scale)

    def decode(self, size: tuple[int, int]) -> np.ndarray:
        """uint8 [H, W, 3] resized to ``size`` = (H, W)."""
        h, w = size
        try:
            if self.img is None:  # libjpeg-turbo, scaled in the DCT domain; strict: a truncated file fails
                img = simplejpeg.decode_jpeg(self.data, colorspace="RGB", min_height=h, min_width=w)
                if img.shape[:2] == (h, w):
                    return img
                img = Image.fromarray(img)
            else:
                img = self.img
                if self.kind == "JPEG":
                    img.draft("RGB", (w, h))  # DCT-domain downscale, still at least w x h
                img = img.convert("RGB")
            if img.size != (w, h):
                img = img.resize((w, h), Image.Resampling.BILINEAR, reducing_gap=None)
            return np.asarray(img, dtype=np.uint8)
        except (OSError, SyntaxError, ValueError) as err:
            raise FrameError(f"corrupt {self.kind} image: {err}") from None


def decode_frame(data: bytes, size: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int]]:
    """bytes -> (uint8 [H, W, 3] resized to ``size`` = (H, W), the frame's own (height, width))."""
    frame = Opened(data)
    return frame.decode(size), frame.hw


class DecodeRate:
    """Decode seconds per produced pixel, per format, so a request's decode time is known from its
    headers before a pixel is decoded. Measured once on this machine (``calibrate``), idle, and
    then fixed: it sizes what a frame costs, not how busy the server is (admission's job). A rate
    that followed the load once ratcheted up under it until every camera frame was refused, and
    with nothing decoded any more it never came down."""

    def __init__(self, jpeg_s_per_px: float = 5e-9, png_s_per_px: float = 2e-8):
        self.s_per_px = {"JPEG": jpeg_s_per_px, "PNG": png_s_per_px}

    def estimate_s(self, frames: list[Opened], size: tuple[int, int]) -> float:
        return sum(f.work_px(size) * self.s_per_px[f.kind] for f in frames)

    def calibrate(self, size: tuple[int, int], runs: int = 3) -> DecodeRate:
        """Time this machine's decoding of a synthetic 1600x900 frame in each format (best of runs)."""
        y, x = np.mgrid[0:900, 0:1600]
        card = np.stack([x * 255 // 1600, y * 255 // 900, (x * y) % 251], -1).astype(np.uint8)
        for kind in ("JPEG", "PNG"):
            buf = io.BytesIO()
            Image.fromarray(card).save(buf, kind)
            best = math.inf
            for _ in range(runs):
                t = time.perf_counter()
                frame = Opened(buf.getvalue())
                frame.decode(size)
                best = min(best, time.perf_counter() - t)
            self.s_per_px[kind] = best / frame.work_px(size)
        return self


def _too_big(w: int | None = None, h: int | None = None) -> str:
    size = f"{w}x{h} px" if w else "the image"
    return f"{size} is out of bounds: at most {MAX_SIDE} px a side and {MAX_PIXELS // 1_000_000} MP"


def scale_ego2img(ego2img: np.ndarray, src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> np.ndarray:
    """ego2img [..., 4, 4] for images of ``src_hw`` -> the same cameras resized to ``dst_hw``.

    A resize scales pixel columns and rows separately, so the projection's u row scales by the
    width ratio and its v row by the height ratio; the planner lifts through this matrix, so a
    16:9 camera resized to the model's 5:3 input stays geometrically exact.
    """
    out = np.array(ego2img, dtype=np.float32, copy=True)
    out[..., 0, :] *= dst_hw[1] / src_hw[1]
    out[..., 1, :] *= dst_hw[0] / src_hw[0]
    return out
