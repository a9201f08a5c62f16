"""The renderer and the agent shapes: geometry agrees with ego2img, occlusion, sky, determinism."""

import dataclasses
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

from model.world import render as render_mod
from model.world.camera import CAMERAS, CameraRig, project
from model.world.classes import AGENT_CLASSES, AGENT_SIZES
from model.world.render import render, render_buffers
from model.world.roads import RoadMap, StraightRoad
from model.world.shapes import agent_parts, transform_parts
from model.world.style import Style, sample_style

FRONT = CAMERAS.index("CAM_FRONT")
RED, BLUE = (1.0, 0.0, 0.0), (0.0, 0.0, 1.0)


@pytest.fixture(scope="module")
def road_map():
    road = StraightRoad(length=300, lanes_fwd=2, lanes_bwd=2, lane_width=3.5, shoulder=1.0,
                        crossings=(170.0,), origin=(-150.0, 0.0), yaw=0.0)  # fmt: skip
    return RoadMap(roads=(road,))


def flat_style(**kw) -> Style:
    """A style with no texture, noise, vignette or fog, and green ground, so colours are exact."""
    green = (0.0, 0.6, 0.0)
    style = sample_style(np.random.default_rng(0))
    return dataclasses.replace(
        style, sky_top=BLUE, sky_horizon=BLUE, asphalt=green, sidewalk=green, curb=green,
        grass=green, dirt=green, white_paint=green, yellow_paint=green, texture=0.0,
        fog_distance=1e9, exposure=1.0, camera_gain=((1.0, 1.0, 1.0),) * 6, vignette=0.0,
        noise_sigma=0.0, ambient=(0.5, 0.5, 0.5), sun_intensity=0.5, sun_dir=(0.0, 0.0, 1.0), **kw,
    )  # fmt: skip


def box(x, y, length, width, height, yaw, rgb, z=0.0) -> np.ndarray:
    return np.array([[x, y, z, length, width, height, yaw, *rgb]])


def box_corners(part: np.ndarray) -> np.ndarray:
    x, y, z, length, width, height, yaw = part[:7]
    lx, ly = np.array([1, 1, -1, -1]) * length / 2, np.array([1, -1, -1, 1]) * width / 2
    c, s = np.cos(yaw), np.sin(yaw)
    xy = np.stack([x + c * lx - s * ly, y + s * lx + c * ly], 1)
    return np.concatenate([np.column_stack([xy, np.full(4, zz)]) for zz in (z, z + height)])


def pixel_bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    rows, cols = np.flatnonzero(mask.any(1)), np.flatnonzero(mask.any(0))
    return rows[0], rows[-1], cols[0], cols[-1]


@pytest.mark.parametrize("size", [(96, 160), (450, 800)])
@pytest.mark.parametrize("placement", [(12.0, -0.5, 0.3), (16.0, 2.5, -0.9)])
def test_silhouette_matches_projected_corners(road_map, size, placement):
    rig = CameraRig.build(*size)
    part = box(*placement[:2], 4.5, 1.9, 1.6, placement[2], RED)
    images, _, ids = render_buffers(
        rig, road_map, (10.0, -1.75, 0.0), part, flat_style(), np.random.default_rng(1)
    )
    uv, depth = project(box_corners(part[0]), rig.cameras[FRONT].ego2img)
    assert (depth > 0).all()
    # A pixel is drawn when its centre is inside the silhouette: centre of column j is j + 0.5.
    expect = (np.ceil(uv[:, 1].min() - 0.5), np.floor(uv[:, 1].max() - 0.5),
              np.ceil(uv[:, 0].min() - 0.5), np.floor(uv[:, 0].max() - 0.5))  # fmt: skip
    assert expect[0] > 0 and expect[1] < size[0] - 1 and expect[2] > 0 and expect[3] < size[1] - 1
    np.testing.assert_allclose(pixel_bbox(ids[FRONT] == 0), expect, atol=1)
    img = images[FRONT].astype(int)
    by_colour = (img[..., 0] > 60) & (img[..., 0] > 2 * img[..., 1]) & (img[..., 0] > 2 * img[..., 2])
    np.testing.assert_allclose(pixel_bbox(by_colour), expect, atol=2)


def test_rectangle_culling_is_exact(road_map, monkeypatch):
    """Parts beside and behind cameras (clipped at the near plane) render as with no culling."""
    rig, style = CameraRig.build(48, 80), flat_style()
    parts = np.concatenate([
        box(1.0, 2.2, 9.0, 1.8, 1.5, 0.1, RED),  # alongside the left cameras, crossing their planes
        box(-6.0, -2.0, 12.0, 2.5, 3.2, 0.0, BLUE),  # a bus beside and behind the ego
        box(0.5, 0.0, 1.0, 1.0, 2.5, 0.0, RED),  # straddles CAM_BACK's plane
        box(20.0, 0.0, 4.0, 1.8, 1.5, 2.0, BLUE),
    ])  # fmt: skip
    _, depth_a, ids_a = render_buffers(
        rig, road_map, (0.0, -1.75, 0.0), parts, style, np.random.default_rng(0)
    )
    pairs = render_mod._pairs

    def full_rects(corners, ego2img, h, w, row_lo=0):
        cam, part, *_ = pairs(corners, ego2img, h, w, row_lo)
        n = len(cam)
        return cam, part, np.full(n, row_lo), np.full(n, h), np.zeros(n, int), np.full(n, w)

    monkeypatch.setattr(render_mod, "_pairs", full_rects)
    _, depth_b, ids_b = render_buffers(
        rig, road_map, (0.0, -1.75, 0.0), parts, style, np.random.default_rng(0)
    )
    np.testing.assert_array_equal(ids_a, ids_b)
    np.testing.assert_array_equal(depth_a, depth_b)
    assert (ids_a >= 0).sum() > 500


def test_near_box_occludes_far_box(road_map):
    rig = CameraRig.build(96, 160)
    near, far = box(8.0, 0.0, 1.0, 1.5, 1.5, 0.0, RED), box(16.0, 0.0, 2.0, 4.0, 3.0, 0.0, BLUE)
    images, depth, ids = render_buffers(
        rig, road_map, (0.0, -1.75, 0.0), np.concatenate([far, near]), flat_style(), np.random.default_rng(0)
    )
    img, cover = images[FRONT].astype(int), ids[FRONT] == 1
    assert cover.sum() > 50 and (ids[FRONT] == 0).sum() > 50  # both visible, the far one around the near
    r0, r1, c0, c1 = pixel_bbox(cover)
    inner = img[r0 + 1 : r1, c0 + 1 : c1]  # shrink by a pixel to stay off the silhouette edge
    assert (inner[..., 0] > inner[..., 2]).all(), "the far box shows through the near one"
    assert (depth[FRONT][cover] < 8.0).all()


def test_sky_above_horizon_ground_below(road_map):
    h, w = 96, 160
    images, depth, ids = render_buffers(
        CameraRig.build(h, w),
        road_map,
        (0.0, -1.75, 0.0),
        np.zeros((0, 10)),
        flat_style(),
        np.random.default_rng(0),
    )
    img = images[FRONT].astype(int)
    sky, ground = img[: h // 2 - 2], img[h // 2 + 2 :]
    assert (sky[..., 2] > 200).all() and (sky[..., :2] < 60).all()
    assert (ground[..., 1] > 2 * ground[..., 2]).all() and (ground[..., 1] > 2 * ground[..., 0]).all()
    assert np.isinf(depth[FRONT][: h // 2]).all() and np.isfinite(depth[FRONT][h // 2 :]).all()
    assert (ids == -1).all()


def test_render_is_deterministic_and_shaped(road_map):
    rng = np.random.default_rng(5)
    sizes = [[np.mean(r) for r in AGENT_SIZES[c]] for c in range(len(AGENT_CLASSES))]
    placed = [agent_parts(c, *sizes[c], rng) for c in range(6)]
    parts = np.concatenate(
        [transform_parts(p, 6.0 + 5 * c, (-1) ** c * 3.0, 0.4 * c) for c, p in enumerate(placed)]
    )
    rig = CameraRig.build(37, 61)  # odd sizes work too
    style = sample_style(np.random.default_rng(3))
    a = render(rig, road_map, (5.0, -1.75, 0.2), parts, style, np.random.default_rng(9))
    b = render(rig, road_map, (5.0, -1.75, 0.2), parts, style, np.random.default_rng(9))
    c = render(rig, road_map, (5.0, -1.75, 0.2), parts, style, np.random.default_rng(10))
    assert a.dtype == np.uint8 and a.shape == (6, 37, 61, 3)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)  # the sensor noise follows the rng
    assert sample_style(np.random.default_rng(3)) == style


def test_ground_is_anchored_to_the_world(road_map):
    """Moving and turning the ego moves the view, not the world: a ground point keeps its
    material and texture whichever pose it is seen from."""
    style = sample_style(np.random.default_rng(2))
    rng = np.random.default_rng(0)
    world = np.column_stack([rng.uniform(-40, 40, 400), rng.uniform(-12, 12, 400)])
    colours = []
    for pose in [(0.0, -1.75, 0.0), (13.0, 2.0, 0.7), (-30.0, -5.0, -2.5)]:
        c, s = np.cos(pose[2]), np.sin(pose[2])
        d = world - pose[:2]
        ego = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]]).astype(np.float32)
        fake = SimpleNamespace(gx=ego[0][None], gy=ego[1][None], far=np.zeros((1, len(world)), bool))
        colours.append(render_mod._ground(fake, road_map, pose, style))
    assert colours[0].std() > 0.01  # textured
    np.testing.assert_allclose(colours[1], colours[0], atol=2e-3)
    np.testing.assert_allclose(colours[2], colours[0], atol=2e-3)


@pytest.mark.parametrize("cls", range(len(AGENT_CLASSES)))
def test_shapes_inside_their_box(cls):
    for seed in range(20):
        rng = np.random.default_rng(seed)
        length, width, height = (rng.uniform(*r) for r in AGENT_SIZES[cls])
        parts = agent_parts(cls, length, width, height, rng)
        assert parts.ndim == 2 and parts.shape[1] == 9 and len(parts) >= 3
        eps = 1e-9
        assert (np.abs(parts[:, 0]) + parts[:, 3] / 2 <= length / 2 + eps).all()
        assert (np.abs(parts[:, 1]) + parts[:, 4] / 2 <= width / 2 + eps).all()
        assert (parts[:, 2] >= -eps).all() and (parts[:, 2] + parts[:, 5] <= height + eps).all()
        assert (parts[:, 3:6] > 0).all() and ((parts[:, 6:] >= 0) & (parts[:, 6:] <= 1)).all()
        # Something reaches each face of the box, so the label is tight.
        assert np.isclose(parts[:, 2].min(), 0) and np.isclose((parts[:, 2] + parts[:, 5]).max(), height)
        a, b = (agent_parts(cls, length, width, height, np.random.default_rng(seed)) for _ in range(2))
        np.testing.assert_array_equal(a, b)


def test_classes_have_distinct_silhouettes():
    """Scaled to a unit box, no two classes fill the same cells: shape, not only size, differs."""
    grid = np.stack(
        np.meshgrid(*(np.linspace(-0.45, 0.45, 10),) * 2, np.linspace(0.05, 0.95, 10)), -1
    ).reshape(-1, 3)
    occupancy = []
    for cls, size in AGENT_SIZES.items():
        dims = np.array([np.mean(r) for r in size])
        p = agent_parts(cls, *dims, np.random.default_rng(0))
        lo = np.column_stack([p[:, :2] - p[:, 3:5] / 2, p[:, 2]]) / dims
        hi = np.column_stack([p[:, :2] + p[:, 3:5] / 2, p[:, 2] + p[:, 5]]) / dims
        occupancy.append(((grid[:, None] >= lo) & (grid[:, None] <= hi)).all(-1).any(-1))
    for i in range(len(occupancy)):
        for j in range(i):
            assert (occupancy[i] != occupancy[j]).mean() > 0.08, (AGENT_CLASSES[i], AGENT_CLASSES[j])


def test_transform_parts_places_and_rotates():
    parts = agent_parts(0, 4.5, 1.8, 1.5, np.random.default_rng(0))
    out = transform_parts(parts, 10.0, -2.0, np.pi / 2)
    assert out.shape == (len(parts), 10)
    np.testing.assert_allclose(out[:, 0], 10.0 - parts[:, 1], atol=1e-12)
    np.testing.assert_allclose(out[:, 1], -2.0 + parts[:, 0], atol=1e-12)
    np.testing.assert_allclose(out[:, 6], np.pi / 2)
    np.testing.assert_array_equal(out[:, 7:], parts[:, 6:])
    np.testing.assert_array_equal(out[:, 2:6], parts[:, 2:6])


def test_import_pulls_no_torch_or_matplotlib():
    code = ("import sys, model.world.render, model.world.shapes, model.world.preview; "
            "assert 'torch' not in sys.modules and 'matplotlib' not in sys.modules")  # fmt: skip
    subprocess.run([sys.executable, "-c", code], check=True)


def test_preview_writes_png(tmp_path, road_map):
    pytest.importorskip("matplotlib")
    from model.world.preview import draw_preview

    rng = np.random.default_rng(0)
    rig = CameraRig.build(48, 80)
    parts = transform_parts(agent_parts(0, 4.5, 1.8, 1.5, rng), 8.0, 0.0, 0.0)
    sample = {
        "images": render(rig, road_map, (0.0, -1.75, 0.0), parts, sample_style(rng), rng),
        "ego2img": rig.ego2img, "command": 2, "ego_status": np.array([5.0, 0.1, 0.0], np.float32),
        "ego_history": np.array([[-10, 0], [-7.5, 0], [-5, 0], [-2.5, 0]], np.float32),
        "ego_future": np.stack([np.arange(1, 7) * 2.5, np.zeros(6)], 1).astype(np.float32),
        "ego_future_mask": np.ones(6, bool),
        "agent_boxes": np.array([[8.0, 0.0, 0.75, 4.5, 1.8, 1.5, 0.0], [0] * 7], np.float32),
        "agent_cls": np.array([0, 0]), "agent_vel": np.array([[3.0, 0.0], [0, 0]], np.float32),
        "agent_future": np.zeros((2, 6, 2), np.float32) + [[8.0, 0.0]],
        "agent_future_mask": np.ones((2, 6), bool), "agent_mask": np.array([True, False]),
        "map_points": np.stack([np.linspace(-30, 30, 20), np.full(20, 1.75)], 1)[None].astype(np.float32),
        "map_cls": np.array([0]), "map_mask": np.array([True]),
        "scenario": "cruise", "tags": ["overtake"],
        "qa": [{"category": "planning", "question": "What should the ego do next?", "answer": "Keep going."}],
    }  # fmt: skip
    out = tmp_path / "preview.png"
    draw_preview(sample, str(out))
    assert out.stat().st_size > 10_000
