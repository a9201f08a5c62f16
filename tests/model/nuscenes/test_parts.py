"""The converter's rules one at a time: VAD's command, the class map, tags and DriveLM QA."""

import json

import numpy as np
import pytest

from model.nuscenes.__main__ import main as nuscenes_cli
from model.world.camera import CameraRig
from model.world.classes import BARRIER, BUS, CAR, CYCLIST, LEFT, PEDESTRIAN, RIGHT, STRAIGHT, TRUCK
from model.world.quaternions import quaternion_matrix, quaternion_yaw
from model.world.reader import WorldReader

from .conftest import DEVKIT, SKIP

pytest.importorskip(DEVKIT, reason=SKIP)

# these import pyquaternion and shapely, the devkit's own dependencies
from model.nuscenes.agents import world_class  # noqa: E402
from model.nuscenes.drivelm import load_drivelm  # noqa: E402
from model.nuscenes.ego import vad_command  # noqa: E402
from model.nuscenes.frames import pose_matrix, yaw_of  # noqa: E402
from model.nuscenes.map import clip_to_range  # noqa: E402


def test_vad_command_is_the_lateral_offset_of_the_last_valid_waypoint():
    fut = np.zeros((6, 2))
    fut[:, 0] = np.arange(1, 7)
    mask = np.ones(6, bool)
    assert vad_command(fut, mask) == STRAIGHT
    fut[-1, 1] = 2.0
    assert vad_command(fut, mask) == LEFT
    fut[-1, 1] = -2.5
    assert vad_command(fut, mask) == RIGHT
    mask[-1] = False  # the last waypoint is past the scene's end: the last valid one decides
    fut[-2, 1] = 0.3
    assert vad_command(fut, mask) == STRAIGHT
    assert vad_command(fut, np.zeros(6, bool)) == STRAIGHT


@pytest.mark.parametrize(
    ("category", "cls"),
    [("vehicle.car", CAR), ("vehicle.emergency.police", CAR), ("vehicle.trailer", TRUCK),
     ("vehicle.construction", TRUCK), ("vehicle.bus.bendy", BUS), ("human.pedestrian.child", PEDESTRIAN),
     ("vehicle.motorcycle", CYCLIST), ("movable_object.barrier", BARRIER),
     ("movable_object.trafficcone", None), ("animal", None), ("vehicle.carriage", None)],
)  # fmt: skip
def test_class_map(category, cls):
    assert world_class(category) == cls


def test_quaternions_round_trip():
    for yaw in (-3.0, -0.4, 0.0, 1.2, 3.1):
        assert yaw_of(quaternion_yaw(yaw)) == pytest.approx(yaw, abs=1e-12)
    rot = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # a camera looking forward
    assert np.allclose(pose_matrix([0, 0, 0], quaternion_matrix(rot))[:3, :3], rot)


def test_clip_keeps_the_runs_inside_the_range():
    line = np.stack([np.linspace(-50, 50, 101), np.full(101, 3.0)], axis=1)
    (piece,) = clip_to_range(line)
    assert piece.shape == (20, 2) and np.allclose(piece[:, 1], 3.0)
    assert piece[0, 0] == pytest.approx(-30, abs=0.25) and piece[-1, 0] == pytest.approx(30, abs=0.25)
    assert clip_to_range(line + [0, 20]) == []  # beside the range


def test_tags_drivelm_and_image_size_reach_the_shards(val_root, tmp_path):
    from nuscenes.nuscenes import NuScenes  # after the module-level skip: the devkit is there

    nusc = NuScenes(version="v1.0-trainval", dataroot=str(val_root), verbose=False)
    scene = nusc.scene[0]
    token = scene["first_sample_token"]
    tag = "<c1,CAM_FRONT,800.0,450.0>"
    drivelm = {scene["token"]: {"scene_description": "", "key_frames": {token: {"QA": {
        "perception": [{"Q": f"What is {tag}?", "A": "A car."}],
        "planning": [{"Q": "What should the ego do?", "A": "Keep going."}],
        "other": [{"Q": "dropped", "A": "dropped"}],
    }}}}}  # fmt: skip
    (tmp_path / "drivelm.json").write_text(json.dumps(drivelm))
    (tmp_path / "tags.json").write_text(json.dumps({"turning": [scene["name"]]}))
    assert load_drivelm(tmp_path / "drivelm.json")[token][0]["objects"] == [tag]
    args = ["convert", "--dataroot", str(val_root), "--version", "v1.0-trainval", "--split", "val", "--out",
            str(tmp_path / "out"), "--image-size", "64x96", "--drivelm", str(tmp_path / "drivelm.json"),
            "--tags", str(tmp_path / "tags.json"), "--scenes", "2"]  # fmt: skip
    assert nuscenes_cli(args) == 0
    reader = WorldReader(tmp_path / "out", "val")
    first = reader.meta[0]
    assert [qa["category"] for qa in first["qa"]] == ["perception", "planning"]
    assert first["qa"][0]["question"] == f"What is {tag}?" and first["qa"][0]["answer"] == "A car."
    assert all(not m["qa"] for m in reader.meta[1:])
    assert len(reader.indices(tag="turning")) == 20 and reader.index["tags"]["turning"] == 20
    # resized from the export's 32x48: the intrinsics scale with the pixels
    assert reader[3]["images"].shape == (6, 64, 96, 3)
    assert np.allclose(reader.labels(3)["ego2img"], CameraRig.build(64, 96).ego2img, atol=1e-4)
