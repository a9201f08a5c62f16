"""Cameras, boxes and roads: the geometry every label and pixel rests on."""

import numpy as np
import pytest

from model.world.camera import CAMERAS, CameraRig, project
from model.world.classes import EGO_LENGTH, EGO_REAR_OVERHANG
from model.world.geometry import box_corners, ego_corners, from_frame, polygons_overlap, to_frame
from model.world.layouts import LAYOUTS, build_layout
from model.world.roads import ASPHALT, CURB, OFFROAD, WHITE_PAINT, YELLOW_PAINT, StraightRoad, map_elements


def test_rig_order_and_yaws():
    rig = CameraRig.build(90, 160)
    assert tuple(c.name for c in rig.cameras) == CAMERAS
    yaws = [np.rad2deg(np.arctan2(c.ego2cam[2, 1], c.ego2cam[2, 0])) for c in rig.cameras]
    np.testing.assert_allclose(yaws, [0, -55, 55, 180, 110, -110], atol=1e-9)
    assert rig.ego2img.shape == (6, 4, 4) and rig.ego2img.dtype == np.float32


def test_known_point_lands_on_its_pixel():
    rig = CameraRig.build(900, 1600)
    front = rig.cameras[0]
    # a point straight ahead on the optical axis lands on the principal point
    uv, depth = project(np.array([[21.7, 0.0, 1.51]]), front.ego2img)
    np.testing.assert_allclose(uv[0], [800.0, 450.0], atol=1e-6)
    assert depth[0] == pytest.approx(20.0)
    # a point 1 m left and 1 m up at 20 m depth moves left and up by f/20 pixels
    f = front.intrinsics[0, 0]
    uv, _ = project(np.array([[21.7, 1.0, 2.51]]), front.ego2img)
    np.testing.assert_allclose(uv[0], [800.0 - f / 20, 450.0 - f / 20], atol=1e-6)
    # the back camera sees a point behind the ego; the front camera has it behind its plane
    _, d_front = project(np.array([[-10.0, 0.0, 1.0]]), front.ego2img)
    uv_back, d_back = project(np.array([[-10.0, 0.0, 1.57]]), rig.cameras[3].ego2img)
    assert d_front[0] < 0 < d_back[0]
    np.testing.assert_allclose(uv_back[0], [800.0, 450.0], atol=1e-6)


def test_rays_reproject_to_their_pixels():
    cam = CameraRig.build(30, 50).cameras[2]
    rays = cam.rays()
    pts = cam.position + 7.0 * rays.reshape(-1, 3)
    uv, depth = project(pts, cam.ego2img)
    v, u = np.mgrid[0:30, 0:50] + 0.5
    np.testing.assert_allclose(uv, np.stack([u.ravel(), v.ravel()], 1), atol=1e-6)
    assert (depth > 0).all()


def test_box_overlap_cases():
    a = box_corners(0, 0, 4, 2, 0)
    assert polygons_overlap(a, box_corners(3.9, 0, 4, 2, 0))
    assert not polygons_overlap(a, box_corners(4.1, 0, 4, 2, 0))
    # rotated: separated only along a diagonal axis
    assert not polygons_overlap(a, box_corners(3.2, 2.2, 2, 2, np.pi / 4))
    assert polygons_overlap(a, box_corners(2.5, 1.2, 2, 2, np.pi / 4))
    batch = polygons_overlap(a[None], np.stack([box_corners(x, 0, 4, 2, 0) for x in (1, 5, -3.5)]))
    assert batch.tolist() == [True, False, True]


def test_ego_box_around_rear_axle():
    c = ego_corners(0.0, 0.0, 0.0)
    assert c[:, 0].max() == pytest.approx(EGO_LENGTH - EGO_REAR_OVERHANG)
    assert c[:, 0].min() == pytest.approx(-EGO_REAR_OVERHANG)


def test_frames_round_trip():
    pose = (3.0, -2.0, 0.7)
    pts = np.random.default_rng(0).normal(size=(10, 2)) * 20
    np.testing.assert_allclose(from_frame(to_frame(pts, pose), pose), pts, atol=1e-9)


def test_road_paint_and_frames():
    road = StraightRoad(
        length=100, lanes_fwd=2, lanes_bwd=1, lane_width=3.5, shoulder=1.0, origin=(0, 0), yaw=0.3
    )
    s, t = road.local(road.world(np.array([10.0, 50.0]), np.array([-2.0, 1.5])))
    np.testing.assert_allclose(s, [10, 50])
    np.testing.assert_allclose(t, [-2, 1.5])
    assert road.t_right == pytest.approx(-8.0) and road.t_left == pytest.approx(4.5)
    from model.world.roads import RoadMap

    rm = RoadMap(roads=(road,))
    pts = road.world(np.array([1.0, 1.0, 1.0, 1.0, 1.0]), np.array([0.0, -3.5, -1.7, -8.1, -20.0]))
    mat = rm.paint(pts)
    assert mat.tolist() == [YELLOW_PAINT, WHITE_PAINT, ASPHALT, CURB, OFFROAD]


@pytest.mark.parametrize("kind", LAYOUTS)
def test_layout_routes_stay_on_the_road(kind):
    lay = build_layout(kind, np.random.default_rng(3))
    for route in lay.routes:
        assert lay.road_map.drivable(route.path.points[2:-2], margin=-0.5).all(), (kind, route.turn)
    # map labels: every kerb point is at a road edge, not inside another road
    for el in map_elements(lay.road_map):
        if el.cls == 2:
            assert not lay.road_map.drivable(el.points, margin=-0.3).any()


def _on_edge(road, point: np.ndarray) -> bool:
    """A world point [2] on the outline of the road's surface, to a micrometre."""
    s, t = road.local(point[None])
    return bool(road.on_road(s, t, margin=1e-6)[0] and not road.on_road(s, t, margin=-1e-6)[0])


@pytest.mark.parametrize("kind", LAYOUTS)
def test_kerbs_end_at_a_road_end_or_on_the_next_road_edge(kind):
    """A kerb stops where its edge enters another road, exactly, so a junction's kerbs meet at
    the corner (the outline of the roads' union, VAD's boundary, turns there too)."""
    road_map = build_layout(kind, np.random.default_rng(3)).road_map
    for el in map_elements(road_map):
        for end in el.points[[0, -1]] if el.cls == 2 else []:
            holders = [r for r in road_map.roads if _on_edge(r, end)]
            at_road_end = any(
                min(abs(s := float(r.local(end[None])[0][0])), abs(s - r.length)) < 1e-6 for r in holders
            )
            assert len(holders) >= 2 or at_road_end, (kind, end)


def test_densify_keeps_corners_so_resampled_points_stay_on_the_line():
    from model.world.labels import densify, resample

    line = np.array([[0.0, 0.0], [3.1, 0.0], [3.1, 2.05]])  # an L with a corner between samples
    dense = densify(line)
    assert (np.linalg.norm(np.diff(dense, axis=0), axis=1) <= 0.25 + 1e-12).all()
    assert any(np.allclose(p, [3.1, 0.0]) for p in dense)
    on_a_leg = [min(abs(y), abs(x - 3.1)) for x, y in resample(dense, 7)]
    assert max(on_a_leg) < 1e-12
    # a metre that floating point makes 1.0000000000001 m is still four steps, as on the other side
    assert len(densify(np.array([[0.0, 0.0], [1.0 + 1e-13, 0.0]]))) == 5
