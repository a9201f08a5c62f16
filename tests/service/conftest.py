"""A real uvicorn server for the service tests (on ``model_repo``, from tests/conftest.py).

Frames are real JPEGs of a rendered scene.
"""

import io
import socket
import threading
import time

import httpx
import numpy as np
import pytest
import uvicorn
from PIL import Image

from model.world.camera import CAMERAS
from model.world.dataset import SceneRenderer, make_scene
from service.app import create_app
from service.settings import Settings


def jpeg_frame(images) -> dict[str, bytes]:
    """A sample's six images [6, H, W, 3] -> {camera: JPEG bytes}, as a camera rig sends them."""
    frame = {}
    for cam, img in zip(CAMERAS, images, strict=True):
        buf = io.BytesIO()
        Image.fromarray(img).save(buf, format="JPEG", quality=90)
        frame[cam] = buf.getvalue()
    return frame


@pytest.fixture(scope="session")
def scene_jpegs():
    """Ten keyframes of one scene at 225x400 (16:9, as a camera), each {camera: JPEG bytes}."""
    samples = SceneRenderer((225, 400)).samples(make_scene("val", 3, 0), qa=False)
    return [jpeg_frame(s["images"]) for s in samples]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(url: str, path: str = "/readyz", timeout_s: float = 60.0) -> bool:
    """Poll ``GET path`` until it answers 200 (the server may not be listening yet)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"{url}{path}", timeout=1).status_code == 200:
                return True
        except httpx.TransportError:
            pass
        time.sleep(0.05)
    return False


class Server:
    """uvicorn serving ``create_app(settings)`` in a thread, on a free loopback port."""

    def __init__(self, settings: Settings):
        self.settings = settings.model_copy(update={"port": free_port()})
        self.url = f"http://127.0.0.1:{self.settings.port}"
        config = uvicorn.Config(create_app(self.settings), host="127.0.0.1", port=self.settings.port,
                                log_level="warning", access_log=False)  # fmt: skip
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self):
        self.thread.start()
        if not wait_for(self.url):
            raise RuntimeError("server did not become ready")
        return self

    def __exit__(self, *exc):
        self.server.should_exit = True
        self.thread.join(10)


@pytest.fixture(scope="module")
def server(model_repo):
    settings = Settings(model_dir=model_repo, models=["tiny", "base"], ort_threads=1, max_batch=4,
                        max_batch_delay_ms=20, warmup_runs=1)  # fmt: skip
    with Server(settings) as s:
        yield s


@pytest.fixture(scope="module")
def ask_server(mllm_repo):
    """The few-step MLLM behind /ask (bounds set low, so tests can cross them) beside its encoder's
    planner."""
    bounds = {"ask_max_new_tokens": 48, "ask_max_question_chars": 300, "frame_cache": 4}
    settings = Settings(model_dir=mllm_repo, models=["tiny"], ask=True, ask_model="mllm", ort_threads=1,
                        warmup_runs=1, **bounds)  # fmt: skip
    with Server(settings) as s:
        yield s


def multipart(frame: dict[str, bytes], meta: dict) -> dict:
    """httpx ``files=`` for one request: a part per camera and the meta JSON."""
    import json

    files = [(cam, (f"{cam}.jpg", data, "image/jpeg")) for cam, data in frame.items()]
    return {"files": files + [("meta", ("meta.json", json.dumps(meta), "application/json"))]}


def waypoints(body: dict) -> np.ndarray:
    return np.array([[w["x"], w["y"]] for w in body["waypoints"]])
