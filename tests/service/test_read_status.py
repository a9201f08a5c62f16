"""A camera-only planner made of a status planner and the motion reader, exported by
``export.read_status`` and served by a real uvicorn: it plans without the ego status and answers
with the motion it read."""

from dataclasses import replace

import httpx
import pytest
import torch

from export.read_status import main as export_read
from model.checkpoint import atomic_save, save_checkpoint
from model.config import TINY
from model.motion_reader import MotionReader, MotionReaderConfig, reader_checkpoint
from model.planner import Planner
from service.settings import Settings
from tests.service.conftest import Server, multipart

META = {"command": "straight", "stream_id": "rig-1"}


@pytest.fixture(scope="module")
def read_repo(tmp_path_factory):
    root = tmp_path_factory.mktemp("read_repo")
    torch.manual_seed(0)
    cfg = replace(TINY, image_size=(32, 48), use_ego_status=True, name="tiny+")
    save_checkpoint(root / "plus.pt", cfg, Planner(cfg), step=1)
    atomic_save(reader_checkpoint(MotionReader(MotionReaderConfig()), step=1), root / "reader.pt")
    out = root / "models" / "tiny_read"
    args = ["--planner", str(root / "plus.pt"), "--reader", str(root / "reader.pt"), "--out", str(out)]
    assert export_read(args) == 0
    return root / "models"


def test_serves_camera_only_and_reads_the_motion(read_repo, scene_jpegs):
    settings = Settings(model_dir=read_repo, models=["tiny_read"], ort_threads=1, warmup_runs=0)
    with Server(settings) as s:

        def plan(k: int) -> httpx.Response:
            return httpx.post(f"{s.url}/plan", params={"model": "tiny_read"}, timeout=30,
                              **multipart(scene_jpegs[k], META))  # fmt: skip

        first, second = plan(0), plan(1)
        assert first.status_code == second.status_code == 200, first.text
        assert "ego_motion" not in first.json()  # one frame shows no motion
        body = second.json()
        assert body["used_previous_frame"] and set(body["ego_motion"]) == {"speed_m_s", "yaw_rate_rad_s"}
        cards = {m["id"]: m for m in httpx.get(f"{s.url}/v1/models").json()["data"]}
        assert not cards["tiny_read"]["uses_ego_status"]
