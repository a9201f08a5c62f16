"""Camera frames in: JPEG or PNG bytes -> uint8 [H, W, 3] at the model's input size.

A camera-size JPEG (1600x900) is decoded with libjpeg's DCT-domain downscaling (PIL's draft
mode picks the largest 1/2, 1/4 or 1/8 scale that still covers the target), which costs a
fraction of a full decode followed by a resize. Sizes are checked from the header before any
pixel is decoded, so a decompression bomb is refused cheaply.
"""

from __future__ import annotations

import io
import warnings

import numpy as np
from PIL import Image

MAX_SIDE = 8192  # px: beyond any automotive camera
MAX_PIXELS = 40_000_000
_MAGIC = {b"\xff\xd8\xff": "JPEG", b"\x89PNG\r\n\x1a\n": "PNG"}


class FrameError(ValueError):
    """A frame that cannot be used; the message says why (it goes back to the client)."""


def sniff(data: bytes) -> str:
    for magic, kind in _MAGIC.items():
        if data.startswith(magic):
            return kind
    raise FrameError("not a JPEG or PNG image")


def decode_frame(data: bytes, size: tuple[int, int]) -> tuple[np.ndarray, tuple[int, int]]:
    """bytes -> (uint8 [H, W, 3] resized to ``size`` = (H, W), the frame's own (height, width))."""
    kind = sniff(data)
    h, w = size
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", Image.DecompressionBombWarning)
            img = Image.open(io.BytesIO(data))
            src_w, src_h = img.size
            if not (0 < src_w <= MAX_SIDE and 0 < src_h <= MAX_SIDE and src_w * src_h <= MAX_PIXELS):
                raise FrameError(_too_big(src_w, src_h))
            if kind == "JPEG":
                img.draft("RGB", (w, h))  # DCT-domain downscale, still at least w x h
            img = img.convert("RGB")
            if img.size != (w, h):
                img = img.resize((w, h), Image.Resampling.BILINEAR, reducing_gap=None)
            return np.asarray(img, dtype=np.uint8), (src_h, src_w)
    except FrameError:
        raise
    except (Image.DecompressionBombError, Image.DecompressionBombWarning):
        raise FrameError(_too_big()) from None  # PIL refused it from the header alone
    except (OSError, SyntaxError, ValueError) as err:
        raise FrameError(f"corrupt {kind} image: {err}") from None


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
