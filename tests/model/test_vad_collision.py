"""VAD's raster collision beside the exact one: hand cases worked out in the comments."""

import numpy as np
import pytest

from model.metrics import collision_metrics, ego_collisions
from model.vad_collision import CELL, cell_centres, ego_cells, occupancy, vad_collisions
from model.world.classes import BARRIER, CAR, PEDESTRIAN

STRAIGHT = np.stack([2.0 * np.arange(1, 7), np.zeros(6)], axis=-1)  # (2, 0) .. (12, 0), heading 0
STEP = 4
WP = STRAIGHT[STEP]  # (10, 0)
HIT = [k == STEP for k in range(6)]
FAR = (0.0, 40.0)


def _traj():
    return STRAIGHT[None].copy()


def _agent(xy, size, yaw=0.0, cls=PEDESTRIAN):
    """One agent at ``xy`` that exists at step STEP alone: boxes [1, 1, 6, 5], mask [1, 1, 6], cls [1, 1]."""
    box = np.array([*xy, *size, yaw], float)
    mask = np.zeros((1, 1, 6), bool)
    mask[..., STEP] = True
    return np.tile(box, (1, 1, 6, 1)), mask, np.array([[cls]])


def test_footprint_sits_half_a_metre_ahead_and_unturned():
    # VAD's footprint at (10, 0): x in [10 - 2.042 + 0.5, 10 + 2.042 + 0.5] = [8.458, 12.542];
    # the exact box from the rear axle: x in [10 - 0.9, 10 + 3.184] = [9.1, 13.184].
    # A 0.5 m pedestrian at x = 8.75 (a cell centre; spans 8.5 .. 9.0): inside VAD's, behind the exact box.
    boxes, mask, cls = _agent((8.75, 0.25), (0.5, 0.5))
    assert vad_collisions(_traj(), boxes, mask, cls)[0].tolist() == HIT
    assert not ego_collisions(_traj(), boxes, mask).any()
    # One at x = 12.9 (spans 12.65 .. 13.15): in the exact box's nose, beyond VAD's (no cell centre
    # of the footprint lies past 12.542: the last is 12.25).
    boxes, mask, cls = _agent((12.9, 0.25), (0.5, 0.5))
    assert not vad_collisions(_traj(), boxes, mask, cls).any()
    assert ego_collisions(_traj(), boxes, mask)[0].tolist() == HIT


def test_footprint_cells_are_the_centres_inside_it():
    cx, okx, cy, oky = ego_cells(WP)
    # x centres in [8.458, 12.542]: 8.75 .. 12.25 (8 cells); y in [-0.925, 0.925]: -0.75 .. 0.75 (4)
    np.testing.assert_allclose(cx[okx], 8.75 + CELL * np.arange(8))
    np.testing.assert_allclose(cy[oky], [-0.75, -0.25, 0.25, 0.75])


def test_barrier_counts_for_exact_not_for_vad():
    for c, vad_hit in ((BARRIER, False), (CAR, True), (PEDESTRIAN, True)):
        boxes, mask, cls = _agent((11.0, 0.0), (2.0, 0.5), cls=c)
        assert vad_collisions(_traj(), boxes, mask, cls)[0].tolist() == (HIT if vad_hit else [False] * 6)
        assert ego_collisions(_traj(), boxes, mask)[0].tolist() == HIT  # every class, for the exact one


def test_rotated_agent_is_filled_by_cell_centres():
    # A 1 x 1 m square turned 45 degrees about a cell centre is a diamond of half-diagonal 0.707 m:
    # it holds its own centre and the four 0.5 m away, not the diagonal ones (0.5 + 0.5 > 0.707).
    g = cell_centres()
    i = int(np.argmin(np.abs(g - 20.25)))
    occ = occupancy(np.array([[g[i], g[i], 1.0, 1.0, np.pi / 4]]))
    expected = np.zeros_like(occ)
    expected[[i, i - 1, i + 1, i, i], [i, i, i, i - 1, i + 1]] = True
    np.testing.assert_array_equal(occ, expected)
    unturned = occupancy(np.array([[g[i], g[i], 1.2, 1.2, 0.0]]))
    assert unturned.sum() == 9  # the 3 x 3 block: the turn is what leaves the corners out
    # the same diamond against the footprint: a cell of the plus shape is a hit, a corner is not.
    cx, okx, cy, oky = ego_cells(WP)
    last_x, top_y = cx[okx][-1], cy[oky][-1]  # the footprint's corner cell (12.25, 0.75)
    for centre, hit in (((last_x + CELL, top_y), True), ((last_x + CELL, top_y + CELL), False)):
        boxes, mask, cls = _agent(centre, (1.0, 1.0), yaw=np.pi / 4)
        assert bool(vad_collisions(_traj(), boxes, mask, cls)[0, STEP]) is hit


def test_matches_the_raster_built_in_full():
    """The fast path (ego cells against nearby agents) equals intersecting the full 200 x 200
    occupancy raster with the footprint's cells, on random scenes."""
    rng = np.random.default_rng(1)
    n, a = 12, 20
    traj = np.cumsum(rng.normal([2.0, 0.0], [0.8, 0.6], (n, 6, 2)), axis=1)
    size = np.concatenate([rng.uniform(0.4, 6, (n, a, 6, 1)), rng.uniform(0.4, 2.5, (n, a, 6, 1))], -1)
    boxes = np.concatenate([rng.uniform(-5, 20, (n, a, 6, 2)), size, rng.uniform(-3, 3, (n, a, 6, 1))], -1)
    mask, cls = rng.random((n, a, 6)) < 0.8, rng.integers(0, 6, (n, a))
    fast = vad_collisions(traj, boxes, mask, cls)
    g = cell_centres()
    px, py = np.meshgrid(g, g, indexing="ij")
    for k in range(n):
        for t in range(6):
            keep = mask[k, :, t] & (cls[k] != BARRIER)
            x, y = traj[k, t, 0] + 0.5, traj[k, t, 1]
            ego = (np.abs(px - x) <= 4.084 / 2) & (np.abs(py - y) <= 1.85 / 2)
            assert (occupancy(boxes[k, keep, t]) & ego).any() == fast[k, t], (k, t)
    assert 0 < fast.sum() < fast.size  # the scenes hold both


def test_gt_collision_steps_are_excluded_under_vad():
    boxes, mask, cls = _agent((10.75, 0.25), (0.5, 0.5))  # on the footprint of (10, 0)
    mask[:] = True  # at every step
    pred = np.tile(WP, (2, 6, 1))  # both plans stand at (10, 0): they collide at every step
    gt = np.stack([np.tile(WP, (6, 1)), np.tile(FAR, (6, 1))])  # frame 0's expert collides too
    args = (pred, gt, np.ones((2, 6), bool), np.repeat(boxes, 2, 0), np.repeat(mask, 2, 0))
    m = collision_metrics(*args, "vad", collision="vad", agent_cls=np.repeat(cls, 2, 0))
    # frame 0 is left out entirely (6 GT-colliding steps); frame 1 collides at each of its 6
    assert m["gt_collision_steps"] == 6 and m["collision"] == "vad"
    assert m["col_1s"] == m["col_3s"] == m["col_all"] == pytest.approx(100.0)
    with pytest.raises(ValueError):
        collision_metrics(*args, "vad", collision="vad")  # VAD's needs the agents' classes
