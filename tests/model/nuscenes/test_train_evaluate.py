"""model.train, model.evaluate and model.visualize read a converted nuScenes set as they read the
world: no code path of their own."""

import json

import numpy as np
import pytest

from model.evaluate import main as evaluate
from model.nuscenes.__main__ import main as nuscenes_cli
from model.train import main as train
from model.visualize import main as visualize
from model.world.reader import WorldReader

from .conftest import DEVKIT, SIZE, SKIP

pytest.importorskip(DEVKIT, reason=SKIP)


def test_train_and_evaluate_on_converted_nuscenes(dataroot, tmp_path):
    data = tmp_path / "nusc"
    for split in ("train", "val"):
        args = ["convert", "--dataroot", str(dataroot), "--version", "v1.0-trainval", "--split", split,
                "--out", str(data), "--image-size", SIZE]  # fmt: skip
        assert nuscenes_cli(args) == 0
    reader = WorldReader(data, "train")
    assert len(reader) == 2 * 20 and reader.image_size == (32, 48)
    assert reader[0]["images"].shape == (6, 32, 48, 3)
    # a scene's last samples have no full future: masked, as nuScenes' ends of scenes are
    assert not reader.labels(19)["ego_future_mask"].any() and reader.labels(13)["ego_future_mask"].all()
    run = tmp_path / "run"
    args = ["--config", "tiny", "--data", str(data), "--out", str(run), "--batch-size", "4", "--workers", "0",
            "--steps", "2"]  # fmt: skip
    assert train(args) == 0
    out = tmp_path / "eval.json"
    assert evaluate(["--checkpoint", str(run / "checkpoint.pt"), "--data", str(data),
                     "--json", str(out)]) == 0  # fmt: skip
    report = json.loads(out.read_text())
    val = report["results"]["val"]
    assert val["samples"] == 40 and val["scenarios"] == {"nuscenes": 40}
    for protocol in ("vad", "standard"):
        tiny = val[protocol]["tiny"]
        # the last 6 samples of each scene lack a full future and are excluded, and counted
        assert tiny["frames"] == 28 and tiny["invalid_frames"] == 12
        assert np.isfinite([tiny["L2_1s"], tiny["L2_2s"], tiny["L2_3s"]]).all()
    png = tmp_path / "plan.png"
    assert visualize(["--checkpoint", str(run / "checkpoint.pt"), "--data", str(data), "--index", "3",
                      "--out", str(png)]) == 0  # fmt: skip
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_convert_resumes_at_the_first_missing_shard(dataroot, tmp_path):
    args = ["convert", "--dataroot", str(dataroot), "--version", "v1.0-trainval", "--split", "val", "--out",
            str(tmp_path), "--image-size", SIZE, "--scenes-per-shard", "1"]  # fmt: skip
    assert nuscenes_cli(args) == 0
    first, second = (tmp_path / "val" / f"shard-0000{i}.images.npy" for i in (0, 1))
    stamp = first.stat().st_mtime_ns
    second.unlink()
    (tmp_path / "val" / "shard-00001.meta.jsonl").unlink()  # as if stopped while writing shard 1
    assert nuscenes_cli(args) == 0
    assert first.stat().st_mtime_ns == stamp and second.is_file()
    assert len(WorldReader(tmp_path, "val")) == 40
