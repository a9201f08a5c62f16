"""Frame decoding: real JPEGs and PNGs at camera size, DCT-domain downscaling, and refusals."""

import io
import struct
import zlib

import numpy as np
import pytest
from PIL import Image

from model.world.camera import CameraRig
from service.decode import DecodeRate, FrameError, Opened, decode_frame, scale_ego2img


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


def test_decode_work_is_known_from_the_header(camera_frame):
    jpeg, png = Opened(_encode(camera_frame, "JPEG")), Opened(_encode(camera_frame, "PNG"))
    assert png.work_px((96, 160)) == 1600 * 900  # a PNG decodes in full
    assert jpeg.work_px((96, 160)) == 200 * 113  # libjpeg's 1/8 scale still covers 160x96
    assert jpeg.work_px((300, 500)) == 800 * 450  # 1/4 would not: 1/2
    rate = DecodeRate(jpeg_s_per_px=1e-9, png_s_per_px=1e-8)
    assert rate.estimate_s([png, jpeg], (96, 160)) == pytest.approx(1600 * 900 * 1e-8 + 200 * 113 * 1e-9)
    rate.calibrate((96, 160), runs=1)  # this machine's own rates, from a synthetic frame
    assert 0 < rate.s_per_px["JPEG"] < 1e-6 and 0 < rate.s_per_px["PNG"] < 1e-6


def test_frames_too_costly_to_decode_are_refused_by_their_headers(model_repo, scene_jpegs):
    """Six 8000x4800 PNGs (a few hundred KB, 230 MP to decode): 422 from the headers alone, and
    the service keeps serving camera-size frames."""
    import httpx

    from service.settings import Settings
    from tests.service.conftest import Server, multipart

    big = _encode(np.zeros((4800, 8000, 3), np.uint8), "PNG")
    assert len(big) < 1_000_000
    settings = Settings(model_dir=model_repo, models=["tiny"], ort_threads=1, warmup_runs=0)
    with Server(settings) as s:
        bombs = {c: big for c in scene_jpegs[0]}
        r = httpx.post(f"{s.url}/plan", timeout=60, **multipart(bombs, {"command": "left"}))
        assert r.status_code == 422 and r.json()["reason"] == "decode_budget", r.text
        assert "8000x4800 PNG" in r.json()["detail"]
        ok = httpx.post(f"{s.url}/plan", timeout=60, **multipart(scene_jpegs[0], {"command": "left"}))
        assert ok.status_code == 200


@pytest.mark.parametrize("mode, kw", [("L", {}), ("CMYK", {}), ("RGB", {"progressive": True})])
def test_grey_cmyk_and_progressive_jpegs_decode_like_pil(camera_frame, mode, kw):
    """libjpeg-turbo converts grey (and reads progressive scans) itself; a CMYK JPEG, which it does
    not convert to RGB, goes through PIL: all three give PIL's own scaled pixels."""
    img = Image.fromarray(camera_frame).convert(mode)
    buf = io.BytesIO()
    img.save(buf, format="JPEG", quality=90, **kw)
    data = buf.getvalue()
    got, src = decode_frame(data, (96, 160))
    ref = Image.open(io.BytesIO(data))
    ref.draft("RGB", (160, 96))
    ref = ref.convert("RGB").resize((160, 96), Image.Resampling.BILINEAR, reducing_gap=None)
    assert src == (900, 1600) and got.shape == (96, 160, 3)
    assert np.abs(got.astype(int) - np.asarray(ref).astype(int)).max() <= 1  # CMYK: PIL's own path, equal


def test_a_jpeg_header_past_the_bounds_is_refused_before_decoding():
    # a real 16x16 JPEG whose SOF0 frame header is rewritten to claim 9000 x 9000
    data = bytearray(_encode(np.zeros((16, 16, 3), np.uint8), "JPEG"))
    sof = data.index(b"\xff\xc0")
    data[sof + 5 : sof + 9] = struct.pack(">HH", 9000, 9000)
    with pytest.raises(FrameError, match="out of bounds"):
        decode_frame(bytes(data), (96, 160))


def test_the_pool_split_decodes_what_one_thread_does_and_names_a_bad_camera(scene_jpegs):
    """decode_in_pool's tasks take the cameras in turn from one queue: the same images as one
    thread decoding them in order, for JPEGs (headers read on the loop) and PNGs among them
    (headers read in the pool), and a corrupt frame, whichever task takes it, gets 422 naming
    its camera."""
    import asyncio
    import time
    from concurrent.futures import ThreadPoolExecutor
    from types import SimpleNamespace

    from model.world.camera import CAMERAS
    from service.planning import decode_frames, decode_in_pool
    from service.schemas import PlanMeta
    from service.settings import Settings
    from service.state import ApiError

    model = SimpleNamespace(image_size=(96, 160))  # all open_frames and the decoders read of a model
    meta = PlanMeta(command="left")
    some_png = dict(scene_jpegs[0])
    some_png[CAMERAS[4]] = _encode(np.asarray(Image.open(io.BytesIO(some_png[CAMERAS[4]]))), "PNG")
    with ThreadPoolExecutor(2) as pool:
        state = SimpleNamespace(settings=Settings(decode_threads=2), decoding=pool, decode_rate=DecodeRate())
        for frames in (scene_jpegs[0], some_png):
            split = decode_in_pool(state, model, meta, frames, time.perf_counter())
            images, ego2img, work_s = asyncio.run(split)
            ref_images, ref_e2i = decode_frames(model, frames, meta)
            np.testing.assert_array_equal(images, ref_images)
            np.testing.assert_array_equal(ego2img, ref_e2i)
            assert images.shape == (6, 96, 160, 3) and work_s > 0
        for cam in (CAMERAS[1], CAMERAS[5]):
            broken = dict(scene_jpegs[0])
            broken[cam] = broken[cam][:200]
            with pytest.raises(ApiError) as err:
                asyncio.run(decode_in_pool(state, model, meta, broken, time.perf_counter()))
            assert err.value.status == 422 and cam in err.value.message


def test_a_failed_camera_empties_the_shared_queue(scene_jpegs):
    """The other tasks of that request stop taking cameras: no decoding for a request already lost."""
    from collections import deque

    from model.world.camera import CAMERAS
    from service.planning import decode_taking
    from service.state import ApiError

    opened = {c: Opened(scene_jpegs[0][c]) for c in CAMERAS}
    whole = scene_jpegs[0][CAMERAS[0]]
    opened[CAMERAS[0]] = Opened(whole[: len(whole) // 2])  # its header reads; its pixels do not
    todo = deque(CAMERAS)
    with pytest.raises(ApiError):
        decode_taking(opened, todo, (96, 160))
    assert not todo
    assert set(decode_taking(opened, deque(CAMERAS[1:]), (96, 160))) == set(CAMERAS[1:])


def test_only_libjpeg_turbo_headers_of_camera_size_are_read_when_slow_is_not_ok(camera_frame):
    """Opened(..., slow_ok=False), as the event loop calls it: a YCbCr camera JPEG opens; a PNG, a CMYK
    JPEG (headers PIL must read) or a file over LOOP_HEADER_BYTES raise SlowHeader; bad bytes are
    still a FrameError."""
    from service.decode import SlowHeader

    assert Opened(_encode(camera_frame, "JPEG"), slow_ok=False).hw == (900, 1600)
    cmyk = io.BytesIO()
    Image.fromarray(camera_frame).convert("CMYK").save(cmyk, format="JPEG")
    for data in (_encode(camera_frame, "PNG"), cmyk.getvalue()):
        with pytest.raises(SlowHeader):
            Opened(data, slow_ok=False)
    with pytest.raises(FrameError):
        Opened(b"not an image", slow_ok=False)
    # a JPEG padded with 1 MB of comment markers, which libjpeg-turbo walks one by one: not on the loop
    small = _encode(camera_frame[:16, :16].copy(), "JPEG")
    crafted = small[:2] + b"\xff\xfe\x00\x02" * (1 << 18) + small[2:]
    with pytest.raises(SlowHeader):
        Opened(crafted, slow_ok=False)
    assert Opened(crafted).hw == (16, 16)  # in the pool it opens as before
