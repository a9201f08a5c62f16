"""Frame decoding: real JPEGs and PNGs at camera size, DCT-domain downscaling, and refusals."""

import io
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from model.world.camera import CameraRig
from service.decode import FrameError, decode_frame, scale_ego2img


def _encode(array: np.ndarray, fmt: str, **kw) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array).save(buf, format=fmt, **kw)
    return buf.getvalue()


@pytest.fixture(scope="module")
def camera_frame():
    """A smooth 1600x900 test card (gradients and blocks), as a camera would send it."""
    y, x = np.mgrid[0:900, 0:1600]
    img = np.stack([x * 255 // 1600, y * 255 // 900, ((x // 200 + y // 150) % 2) * 200], -1)
    return img.astype(np.uint8)


def test_camera_jpeg_downscales_close_to_a_full_decode(camera_frame):
    data = _encode(camera_frame, "JPEG", quality=90)
    got, src = decode_frame(data, (96, 160))
    assert got.shape == (96, 160, 3) and got.dtype == np.uint8 and src == (900, 1600)
    full = Image.open(io.BytesIO(data)).convert("RGB").resize((160, 96), Image.Resampling.BILINEAR)
    assert np.abs(got.astype(int) - np.asarray(full).astype(int)).mean() < 6.0


def test_png_and_exact_size_pass_through(camera_frame):
    small = camera_frame[:96, :160].copy()
    got, src = decode_frame(_encode(small, "PNG"), (96, 160))
    np.testing.assert_array_equal(got, small)
    assert src == (96, 160)


@pytest.mark.parametrize(
    "data, message",
    [
        (b"hello world", "not a JPEG or PNG"),
        (b"\xff\xd8\xff\xe0" + b"\x00" * 64, "corrupt JPEG"),
    ],
)
def test_refuses_non_images_and_corrupt_bytes(data, message):
    with pytest.raises(FrameError, match=message):
        decode_frame(data, (96, 160))


def test_refuses_a_truncated_jpeg(camera_frame):
    data = _encode(camera_frame, "JPEG")
    with pytest.raises(FrameError, match="corrupt JPEG"):
        decode_frame(data[: len(data) // 3], (96, 160))


def test_refuses_a_decompression_bomb_from_its_header():
    # a valid PNG header claiming 60000 x 60000 pixels, with one tiny compressed row
    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    header = struct.pack(">IIBBBBB", 60000, 60000, 8, 2, 0, 0, 0)
    body = chunk(b"IHDR", header) + chunk(b"IDAT", zlib.compress(b"\x00")) + chunk(b"IEND", b"")
    data = b"\x89PNG\r\n\x1a\n" + body
    with pytest.raises(FrameError, match="out of bounds"):
        decode_frame(data, (96, 160))


def test_scaled_ego2img_projects_like_the_rig_at_the_new_size():
    big, small = CameraRig.build(900, 1600), CameraRig.build(96, 160)
    scaled = scale_ego2img(big.ego2img, (900, 1600), (90, 160))
    np.testing.assert_allclose(scaled, CameraRig.build(90, 160).ego2img, rtol=1e-5, atol=1e-4)
    # 16:9 into 5:3: u scales by the width ratio, v by the height ratio
    s2 = scale_ego2img(big.ego2img, (900, 1600), (96, 160))
    np.testing.assert_allclose(s2[:, 0], small.ego2img[:, 0], rtol=1e-5, atol=1e-4)
    assert not np.allclose(s2[:, 1], small.ego2img[:, 1])
