"""The round trip: world -> export-nuscenes -> nuscenes-devkit -> convert -> WorldReader gives the
world's labels back (issue 18's bars: ego future 1e-3 m, boxes 1e-2 m, map points 5e-2 m, classes
and commands equal)."""

from pathlib import Path

import numpy as np
import pytest

from model.nuscenes.__main__ import main as nuscenes_cli
from model.world.camera import CAMERAS
from model.world.classes import DIVIDER, PED_CROSSING
from model.world.reader import WorldReader
from model.world.scenes import FRAMES, FUTURE, HISTORY

from .conftest import DEVKIT, SKIP

map_api = pytest.importorskip(DEVKIT, reason=SKIP)
NuScenes = pytest.importorskip("nuscenes.nuscenes", reason=SKIP).NuScenes
create_splits_scenes = pytest.importorskip("nuscenes.utils.splits", reason=SKIP).create_splits_scenes

# these import pyquaternion and shapely, the devkit's own dependencies
from model.nuscenes.ego import vad_command  # noqa: E402
from model.nuscenes.roundtrip import measure  # noqa: E402

SAMPLES_PER_SCENE = HISTORY + FRAMES + FUTURE


def pairs(world, converted):
    """(world sample, converted sample, world meta, converted meta) of every world keyframe."""
    w, c = WorldReader(world, "val"), WorldReader(converted, "val")
    scenes = sorted({m["scene"] for m in w.meta})
    at = {(m["scene"], m["frame"]): j for j, m in enumerate(c.meta)}
    for i, m in enumerate(w.meta):
        j = at[(scenes.index(m["scene"]), m["frame"] + HISTORY)]
        yield w.labels(i), c.labels(j), m, c.meta[j]


def test_the_devkit_loads_the_export(val_root):
    nusc = NuScenes(version="v1.0-trainval", dataroot=str(val_root), verbose=False)
    assert [s["name"] for s in nusc.scene] == create_splits_scenes()["val"][:3]  # the official split's names
    assert len(nusc.sample) == 3 * SAMPLES_PER_SCENE
    sample = nusc.get("sample", nusc.scene[0]["first_sample_token"])
    assert sorted(sample["data"]) == sorted(CAMERAS)
    categories = {nusc.get("sample_annotation", a)["category_name"] for a in sample["anns"]}
    assert categories and categories <= {c["name"] for c in nusc.category}
    path, boxes, intrinsic = nusc.get_sample_data(sample["data"]["CAM_FRONT"])  # the devkit's own reading
    assert Path(path).is_file() and intrinsic.shape == (3, 3) and boxes
    nusc_map = map_api.NuScenesMap(dataroot=str(val_root), map_name="boston-seaport")
    assert nusc_map.lane_divider and nusc_map.ped_crossing and nusc_map.road_segment
    x, y = nusc.get("ego_pose", nusc.get("sample_data", sample["data"]["CAM_FRONT"])["ego_pose_token"])[
        "translation"
    ][:2]
    near = nusc_map.get_records_in_patch((x - 30, y - 30, x + 30, y + 30), ["lane_divider", "road_segment"])
    assert near["lane_divider"] and near["road_segment"]


def test_round_trip_gives_the_worlds_labels(world, converted_val):
    n = 0
    for a, b, m, cm in pairs(world, converted_val):
        n += 1
        assert b["ego_future_mask"].all()
        assert np.abs(a["ego_future"] - b["ego_future"]).max() < 1e-3
        assert np.abs(a["ego_history"] - b["ego_history"]).max() < 1e-3
        assert np.abs(a["ego_status"] - b["ego_status"]).max() < 1e-4  # from the CAN bus expansion
        assert np.abs(a["ego2img"] - b["ego2img"]).max() < 1e-3 * np.abs(a["ego2img"]).max()
        # VAD's command rule, applied to the world's own future
        assert b["command"] == vad_command(a["ego_future"], a["ego_future_mask"])
        ma, mb = a["agent_mask"], b["agent_mask"]
        assert ma.sum() == mb.sum()
        assert np.abs(a["agent_boxes"][ma] - b["agent_boxes"][mb]).max(initial=0) < 1e-2
        assert (a["agent_cls"][ma] == b["agent_cls"][mb]).all()
        assert (a["agent_future_mask"][ma] == b["agent_future_mask"][mb]).all()
        assert np.abs(a["agent_future"][ma] - b["agent_future"][mb]).max(initial=0) < 1e-2
        # the devkit's velocity is a central difference over +-0.5 s, the world's is instantaneous
        assert np.abs(a["agent_vel"][ma] - b["agent_vel"][mb]).max(initial=0) < 0.5
        for cls in (DIVIDER, PED_CROSSING):  # piece for piece
            pa = a["map_points"][a["map_mask"] & (a["map_cls"] == cls)]
            pb = b["map_points"][b["map_mask"] & (b["map_cls"] == cls)]
            assert len(pa) == len(pb), (m, cls)
            for piece in pa:
                assert np.abs(pb - piece).max(axis=(1, 2)).min() < 5e-2
        assert cm["scenario"] == "nuscenes" and cm["sample_token"]
    assert n == 30


def test_boundaries_follow_the_same_kerbs(world, converted_val, val_root, capsys):
    """The boundary is VAD's: the outline of the union of road polygons, cut into pieces at other
    places than the world's kerb pieces, so points are compared with the other side's geometry.
    Every world boundary point lies on the converter's outline and every converted point on the
    world's kerbs, corners included: a kerb runs on to where its edge enters the next road."""
    rt = measure(world, val_root, converted_val)
    assert rt.samples == 30 and not rt.mismatches
    assert rt.boundary_on_outline < 1e-3 and rt.boundary_on_kerbs < 1e-3
    assert rt.boundary_off_share == 0
    assert rt.map_points < 5e-2 and rt.agent_boxes < 1e-2 and rt.ego_future < 1e-3 and rt.passes()
    args = ["roundtrip", "--world", str(world), "--dataroot", str(val_root),
            "--converted", str(converted_val)]  # fmt: skip
    assert nuscenes_cli(args) == 0
    assert "classes and commands equal): met" in capsys.readouterr().out
