"""The motion reader (a CNN over two frames' ground maps), its training, and the camera-only
planner that feeds its reading to a status planner (``model.read_status``)."""

import json

import numpy as np
import pytest
import torch

from model.checkpoint import load_model
from model.evaluate import main as evaluate
from model.motion_reader import MotionReader, MotionReaderConfig, load_reader
from model.odometry_probe import main as probe
from model.read_status import KEYFRAME_S, ReadStatusPlanner
from model.train_motion import augment
from model.train_motion import main as train_motion
from model.world.camera import CameraRig
from model.world.reader import WorldReader


def test_augment_mirrors_left_right_and_plays_backwards():
    cur = torch.arange(2 * 4 * 3, dtype=torch.float32).reshape(1, 2, 4, 3).repeat(64, 1, 1, 1)
    prev = -cur
    target = torch.tensor([[2.0, 0.1]]).repeat(64, 1)
    a_cur, a_prev, a_target = augment(cur, prev, target, torch.Generator().manual_seed(0))
    kinds = set()
    for c, p, t in zip(a_cur, a_prev, a_target, strict=True):
        back = bool(t[0] < 0)
        mirror = bool((t[1] < 0) != back)
        first, second = (prev[0], cur[0]) if back else (cur[0], prev[0])
        if mirror:
            first, second = first.flip(-1), second.flip(-1)
        torch.testing.assert_close(c, first)
        torch.testing.assert_close(p, second)
        assert t.abs().tolist() == pytest.approx([2.0, 0.1])
        kinds.add((back, mirror))
    assert len(kinds) == 4  # each of the four kinds drawn


def test_no_previous_frame_reads_no_motion():
    reader = MotionReader(MotionReaderConfig()).eval()
    ground = torch.rand(3, reader.state_channels, 20, 10)
    motion = reader(ground, ground.flip(0), torch.tensor([1.0, 0.0, 1.0]))
    assert motion.shape == (3, 2)
    assert motion[1].abs().max() == 0 and motion[0].abs().max() > 0


def test_resumed_training_reproduces_the_straight_run(small_world, tmp_path):
    base = ["--data", str(small_world), "--batch-size", "4", "--steps", "3"]
    assert train_motion([*base, "--out", str(tmp_path / "straight")]) == 0
    assert train_motion([*base, "--out", str(tmp_path / "resumed"), "--stop-at", "2"]) == 0
    assert train_motion([*base, "--out", str(tmp_path / "resumed"), "--resume"]) == 0
    a, b = (load_reader(tmp_path / r / "checkpoint.pt").state_dict() for r in ("straight", "resumed"))
    for k in a:
        torch.testing.assert_close(a[k], b[k])
    rows = [json.loads(line) for line in (tmp_path / "resumed" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2, 3]
    # the checkpoint says what it was trained on, as model.train's do
    state = torch.load(tmp_path / "resumed" / "checkpoint.pt", map_location="cpu", weights_only=False)
    record = state["args"]
    assert record["steps"] == 3 and record["train_split"]["split"] == "train"
    assert record["train_split"]["samples"] == len(WorldReader(small_world, "train"))


def test_a_checkpoint_of_something_else_is_refused(checkpoints):
    with pytest.raises(ValueError, match="not a motion reader"):
        load_reader(checkpoints["ad_mlp"])


def test_the_status_planner_plans_on_the_status_read(plus_and_reader):
    plus, reader_path = plus_and_reader
    planner = load_model(plus)[0].eval()
    reader = load_reader(reader_path)
    model = ReadStatusPlanner(planner, reader, accel=True).eval()
    torch.manual_seed(0)
    frames = [torch.randint(0, 255, (1, 6, 3, 32, 48), dtype=torch.uint8) for _ in range(3)]
    ego2img = torch.from_numpy(CameraRig.build(32, 48).ego2img[None]).float()
    command = torch.tensor([2])
    true_status = torch.tensor([[5.0, 1.0, 0.1]])  # ignored
    state, has, outs = None, torch.zeros(1), []
    with torch.no_grad():
        for images in frames:
            out = model(images, ego2img, command, true_status, state, has)
            state, has = out["bev_state"], torch.ones(1)
            outs.append(out)
        maps = [reader.ground(im, ego2img) for im in frames]
        m2 = reader(maps[1], maps[0], torch.ones(1))
        m3 = reader(maps[2], maps[1], torch.ones(1))
        assert outs[0]["ego_status_read"].abs().max() == 0  # the first frame plans at rest
        speed2, speed3 = m2[0, 0] / KEYFRAME_S, m3[0, 0] / KEYFRAME_S
        first = torch.stack([speed2, 0 * speed2, m2[0, 1] / KEYFRAME_S])  # no acceleration from one reading
        torch.testing.assert_close(outs[1]["ego_status_read"][0], first)
        want = torch.stack([speed3, (speed3 - speed2) / KEYFRAME_S, m3[0, 1] / KEYFRAME_S])
        torch.testing.assert_close(outs[2]["ego_status_read"][0], want)
        c = planner.state_shape[0]
        direct = planner(frames[2], ego2img, command, want[None], outs[1]["bev_state"][:, :c], torch.ones(1))
    torch.testing.assert_close(outs[2]["trajectory"], direct["trajectory"])
    assert outs[2]["bev_state"].shape[1:] == model.state_shape


def test_a_planner_without_the_status_is_refused(checkpoints, plus_and_reader):
    with pytest.raises(ValueError, match="does not read the ego status"):
        ReadStatusPlanner(load_model(checkpoints["tiny"])[0], load_reader(plus_and_reader[1]))


def test_evaluate_and_probe_read_the_status(small_world, checkpoints, plus_and_reader, tmp_path, capsys):
    plus, reader = (str(p) for p in plus_and_reader)
    out = tmp_path / "eval.json"
    data = ["--data", str(small_world)]
    assert evaluate(["--checkpoint", plus, *data, "--read-status", reader, "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["read_status"] == {"reader": reader, "accel": False}
    assert report["odometry"]["frames"] > 0  # the reading is scored against the ego's track
    assert "tiny_read," in capsys.readouterr().out
    assert evaluate(["--checkpoint", str(checkpoints["tiny"]), *data, "--read-status", reader]) == 2
    assert "does not read the ego status" in capsys.readouterr().err
    table = tmp_path / "probe.json"
    picture = tmp_path / "speeds.png"
    assert probe([*data, "--reader", reader, "--json", str(table), "--scatter", str(picture)]) == 0
    assert np.isfinite(json.loads(table.read_text())["all"]["err_median"])
    assert picture.stat().st_size > 10_000
    assert probe([*data, "--reader", str(checkpoints["ad_mlp"])]) == 2


def test_export_writes_a_camera_only_graph(plus_and_reader, tmp_path):
    from export.read_status import main as export_read

    plus, reader = (str(p) for p in plus_and_reader)
    out = tmp_path / "tiny_read"
    assert export_read(["--planner", plus, "--reader", reader, "--out", str(out)]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    names = [t["name"] for t in manifest["inputs"]]
    assert names == ["images", "ego2img", "command", "prev_bev", "has_prev"]  # no ego status
    assert "ego_motion" in [t["name"] for t in manifest["outputs"]]
    assert manifest["name"] == "tiny_read" and manifest["uses_ego_status"] is False
    assert max(manifest["export"]["parity"].values()) < 1e-3
    assert set(manifest["files"]) == {"planner.onnx", "reader.pt"}
    assert load_reader(out / "reader.pt").cfg.bev_size == (20, 10)
    assert export_read(["--planner", plus, "--reader", plus, "--out", str(tmp_path / "bad")]) == 2


def test_a_status_read_off_the_previous_frame_goes_with_it(small_world):
    from dataclasses import replace

    from model.config import TINY
    from model.data import WorldDataset, collate
    from model.families import planner_forward
    from model.planner import Planner

    batch = collate([WorldDataset(str(small_world), "train")[i] for i in (1, 2)])
    batch["read_status"] = torch.tensor([[4.0, 0.0, 0.1], [6.0, 0.0, -0.1]])
    torch.manual_seed(0)
    cfg = replace(TINY, image_size=(32, 48), use_ego_status=True)
    model = Planner(cfg).eval()
    with torch.no_grad():
        for drop, status in ((1.0, torch.zeros(2, 3)), (0.0, batch["read_status"])):
            out, used = planner_forward(model, batch, replace(cfg, prev_bev_drop=drop), torch.Generator())
            prev = model.lift_bev(batch["prev_images"], batch["ego2img"])
            want = model(batch["images"], batch["ego2img"], batch["command"], status, prev, used)
            torch.testing.assert_close(out["trajectory"], want["trajectory"])
            assert used.tolist() == ([0.0, 0.0] if drop else batch["has_prev"].tolist())


def test_train_on_the_status_read(small_world, plus_and_reader, tmp_path, capsys):
    from model.train import main as train

    reader = str(plus_and_reader[1])
    base = ["--config", "tiny", "--data", str(small_world), "--batch-size", "4", "--workers", "0",
            "--steps", "2"]  # fmt: skip
    assert train([*base, "--ego-status", "--read-status", reader, "--out", str(tmp_path / "a")]) == 0
    assert load_model(tmp_path / "a" / "checkpoint.pt")[0].cfg.use_ego_status
    assert train([*base, "--read-status", reader, "--out", str(tmp_path / "b")]) == 2
    assert "needs --ego-status" in capsys.readouterr().err
