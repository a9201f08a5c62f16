"""Open-loop planning metrics: every expected number below is worked out by hand in the comments."""

import numpy as np
import pytest

from model.metrics import (
    collision_metrics,
    constant_velocity,
    ego_collisions,
    headings,
    l2_errors,
    l2_metrics,
    metric_table,
    planning_metrics,
)
from model.world.geometry import box_corners, ego_corners, polygons_overlap

STRAIGHT = np.stack([2.0 * np.arange(1, 7), np.zeros(6)], axis=-1)  # 4 m/s along +x: (2, 0) .. (12, 0)
REST = np.zeros((6, 2))
FAR = (0.0, 40.0)


def _l2_frames():
    """Frame 0 has per-waypoint errors 1, 3, 5, 2, 4, 9; frame 1 is exact; frame 2 is invalid."""
    gt = np.repeat(STRAIGHT[None], 3, axis=0)
    pred = gt.copy()
    pred[0] += [(1, 0), (0, 3), (3, 4), (0, -2), (-4, 0), (0, 9)]
    pred[2] += 100.0  # would dominate every number if the invalid frame leaked in
    mask = np.ones((3, 6), bool)
    mask[2, -1] = False
    return pred, gt, mask


def _agents(positions, size=(1.0, 1.0), yaw=0.0):
    """One agent per frame: positions [N, 6, 2] -> boxes [N, 1, 6, 5] and a mask [N, 1, 6]."""
    pos = np.asarray(positions, float)
    boxes = np.concatenate([pos, np.broadcast_to([*size, yaw], (*pos.shape[:-1], 3))], axis=-1)
    return boxes[:, None], np.ones((len(pos), 1, 6), bool)


def _at_step(xy, step):
    """Positions [6, 2] of an agent that stands at ``xy`` at step index ``step`` and far away else."""
    pos = np.tile(FAR, (6, 1))
    pos[step] = xy
    return pos


def test_l2_errors_per_waypoint():
    pred, gt, _ = _l2_frames()
    np.testing.assert_allclose(l2_errors(pred, gt)[:2], [[1, 3, 5, 2, 4, 9], [0] * 6])


def test_l2_vad_protocol_is_cumulative_mean():
    m = l2_metrics(*_l2_frames(), protocol="vad")
    # frame 0: 1 s = (1+3)/2 = 2, 2 s = (1+3+5+2)/4 = 2.75, 3 s = 24/6 = 4; frame 1 is 0; mean of 2 frames
    assert m["L2_1s"] == pytest.approx(1.0)
    assert m["L2_2s"] == pytest.approx(1.375)
    assert m["L2_3s"] == pytest.approx(2.0)
    assert m["L2_avg"] == pytest.approx((1.0 + 1.375 + 2.0) / 3)
    assert m["L2_all"] == pytest.approx(2.0)
    assert (m["frames"], m["invalid_frames"]) == (2, 1)


def test_l2_standard_protocol_is_value_at_waypoint():
    m = l2_metrics(*_l2_frames(), protocol="standard")
    # frame 0: waypoint 2 -> 3, waypoint 4 -> 2, waypoint 6 -> 9; halved by the exact frame 1
    assert m["L2_1s"] == pytest.approx(1.5)
    assert m["L2_2s"] == pytest.approx(1.0)
    assert m["L2_3s"] == pytest.approx(4.5)
    assert m["L2_avg"] == pytest.approx(7.0 / 3)
    assert m["L2_all"] == pytest.approx(2.0)  # (24/6 + 0) / 2
    assert (m["frames"], m["invalid_frames"]) == (2, 1)


def test_unknown_protocol_rejected():
    with pytest.raises(ValueError):
        l2_metrics(*_l2_frames(), protocol="nuscenes")


def test_headings_follow_motion_and_hold_on_tiny_steps():
    traj = np.array([[1, 0], [1, 1], [1, 1.01], [1, 1.01], [0, 1.01], [0, 1.01]])
    np.testing.assert_allclose(headings(traj), [0, np.pi / 2, np.pi / 2, np.pi / 2, np.pi, np.pi])
    np.testing.assert_allclose(headings(REST), np.zeros(6))  # at rest from the start: heading 0
    np.testing.assert_allclose(headings(REST, yaw0=0.3), np.full(6, 0.3))


@pytest.mark.parametrize("step", range(6))
def test_agent_on_a_waypoint_hits_only_at_its_time(step):
    # The ego box reaches 3.18 m ahead of the axle, so the waypoint before also covers the spot:
    # only matching the agent's time to the waypoint's keeps the hit to one step.
    boxes, mask = _agents([_at_step(STRAIGHT[step], step)])
    np.testing.assert_array_equal(ego_collisions(STRAIGHT[None], boxes, mask)[0], np.arange(6) == step)


def test_collision_rates_for_agent_on_waypoint_3():
    boxes, mask = _agents([_at_step(STRAIGHT[2], 2)])  # hits at step 3 (index 2) only
    args = (STRAIGHT[None], REST[None], np.ones((1, 6), bool), boxes, mask)
    vad = collision_metrics(*args, protocol="vad")
    # cumulative: 1 s = 0/2, 2 s = 1/4, 3 s = 1/6
    assert [vad[k] for k in ("col_1s", "col_2s", "col_3s")] == pytest.approx([0.0, 25.0, 100 / 6])
    assert vad["col_avg"] == pytest.approx((25.0 + 100 / 6) / 3)
    assert vad["col_all"] == pytest.approx(100 / 6)
    std = collision_metrics(*args, protocol="standard")
    # steps 2, 4 and 6 are clear; only Ave_all sees step 3
    assert [std[k] for k in ("col_1s", "col_2s", "col_3s", "col_avg")] == pytest.approx([0, 0, 0, 0])
    assert std["col_all"] == pytest.approx(100 / 6)
    boxes, mask = _agents([_at_step(STRAIGHT[3], 3)])  # on waypoint 4: the standardized 2 s value
    std = collision_metrics(STRAIGHT[None], REST[None], np.ones((1, 6), bool), boxes, mask, "standard")
    assert [std[k] for k in ("col_1s", "col_2s", "col_3s")] == pytest.approx([0, 100, 0])


def test_agent_beside_the_path_and_touching_do_not_collide():
    # a parked 4.5 x 1.9 m car at x = 6 (spans 3.75 .. 8.25); the ego is 1.85 m wide
    for y, expected in ((0.925 + 0.95 + 0.3, [0] * 6), (0.925 + 0.95, [0] * 6), (1.8, [1, 1, 1, 1, 0, 0])):
        boxes, mask = _agents([np.tile((6.0, y), (6, 1))], size=(4.5, 1.9))
        # ego at x = 2k spans [2k - 0.9, 2k + 3.184]: overlaps the car's x range for k = 1 .. 4
        np.testing.assert_array_equal(
            ego_collisions(STRAIGHT[None], boxes, mask)[0], np.array(expected, bool)
        )


def test_steps_where_ground_truth_collides_are_excluded():
    agent = _at_step(STRAIGHT[2], 2)
    boxes, mask = _agents([agent, agent, agent])
    pred = np.stack([STRAIGHT, STRAIGHT, STRAIGHT])
    gt = np.stack([STRAIGHT, REST, REST])  # frame 0's ground truth hits the agent at step 3 itself
    gt_mask = np.ones((3, 6), bool)
    gt_mask[2, 0] = False  # frame 2 (a colliding plan) is invalid and must not count anywhere
    vad = collision_metrics(pred, gt, gt_mask, boxes, mask, "vad")
    assert vad["gt_collision_steps"] == 1
    # frame 0 keeps 5 steps (none colliding), frame 1 keeps 6 with one collision at step 3
    assert vad["col_1s"] == pytest.approx(0.0)
    assert vad["col_2s"] == pytest.approx(100 / 7)  # 3 + 4 evaluable steps
    assert vad["col_3s"] == pytest.approx(100 / 11)  # 5 + 6
    assert vad["col_all"] == pytest.approx(100 / 11)
    std = collision_metrics(pred, gt, gt_mask, boxes, mask, "standard")
    assert std["col_all"] == pytest.approx(100 / 11) and std["col_3s"] == 0.0


def test_heading_along_the_trajectory_matters():
    diag = 1.5 * np.arange(1, 7)[:, None] * np.ones(2)  # 45 degrees to the left
    wp, u = diag[2], np.array([1.0, 1.0]) / np.sqrt(2)
    ahead = wp + 2.9 * u  # inside the nose of a box turned 45 degrees, 0.9 m above an unturned one
    beside = wp + np.array([2.5, -0.5])  # inside an unturned box, 2.1 m off the axis of a turned one
    for xy, hit_turned, hit_unturned in ((ahead, True, False), (beside, False, True)):
        boxes, mask = _agents([np.tile(xy, (6, 1))], size=(0.4, 0.4))
        mask[:, :, [0, 1, 3, 4, 5]] = False  # the agent exists at step 3 only
        assert ego_collisions(diag[None], boxes, mask)[0].tolist() == [False, False, hit_turned] + [False] * 3
        unturned = ego_corners(wp[0], wp[1], 0.0)
        assert bool(polygons_overlap(unturned, box_corners(*xy, 0.4, 0.4, 0.0))) is hit_unturned


def test_constant_velocity_reproduces_straight_constant_speed():
    t_hist, t_fut = np.array([-2.0, -1.5, -1.0, -0.5]), 0.5 * np.arange(1, 7)
    u = np.array([np.cos(0.5), np.sin(0.5)])
    hist = np.stack([4.0 * t_hist[:, None] * u, 2.0 * t_hist[:, None] * [-1.0, 0.0], np.zeros((4, 2))])
    status = np.array([[4.0, 0, 0], [-2.0, 0, 0], [3.0, 0, 0]])
    out = constant_velocity(hist, status)
    np.testing.assert_allclose(out[0], 4.0 * t_fut[:, None] * u)  # 4 m/s along 0.5 rad
    np.testing.assert_allclose(out[1], -2.0 * t_fut[:, None] * [1.0, 0.0])  # reversing at 2 m/s
    np.testing.assert_allclose(out[2], 3.0 * t_fut[:, None] * [1.0, 0.0])  # history at rest: status speed


def test_metric_table_rows_and_numbers():
    pred, gt, mask = _l2_frames()
    empty = (np.zeros((1, 0, 6, 5)), np.zeros((1, 0, 6), bool))  # no agents: collision 0
    cls = np.zeros((1, 0), np.int64)
    rows = {
        "constant velocity": planning_metrics(pred[:1], gt[:1], mask[:1], *empty, "vad", cls),
        "AD-MLP": planning_metrics(gt[:1], gt[:1], mask[:1], *empty, "vad", cls),
        "VAD-Tiny": planning_metrics(pred[:2], gt[:2], mask[:2], *empty, "vad", np.zeros((2, 0), np.int64)),
    }
    assert rows["AD-MLP"]["collision"] == "vad"
    table = metric_table(rows, "vad")
    lines = table.strip().splitlines()
    assert len(lines) == 5 and "VAD evaluation, VAD collision" in lines[0]
    # no Ave_all under the VAD protocol (it would be the 3 s value again): 1s, 2s, 3s, Ave twice
    assert "Ave_all" not in table and "Ave_{1,2,3s}" not in table
    assert lines[0].count("| L2 Ave |") == 1 and lines[0].count("| Col. Ave |") == 1
    assert lines[2] == "| constant velocity | 2.00 | 2.75 | 4.00 | 2.92 |" + " 0.00 |" * 4 + " 1 |"
    assert lines[3].startswith("| AD-MLP | 0.00 |") and lines[4].endswith(" 2 |")
    with pytest.raises(ValueError):
        metric_table(rows, "standard")


def test_standard_table_keeps_both_averages_and_names_its_collision():
    pred, gt, mask = _l2_frames()
    empty = (np.zeros((2, 0, 6, 5)), np.zeros((2, 0, 6), bool))
    rows = {"VAD-Tiny": planning_metrics(pred[:2], gt[:2], mask[:2], *empty, "standard")}
    lines = metric_table(rows, "standard").strip().splitlines()
    assert "standardized, exact collision" in lines[0]
    assert "| L2 Ave_{1,2,3s} | L2 Ave_all |" in lines[0]
    assert "| Col. Ave_{1,2,3s} | Col. Ave_all |" in lines[0]
    # 1.5, 1.0, 4.5, Ave_{1,2,3s} 7/3, Ave_all 2.0 (as the standardized L2 test above)
    assert lines[2] == "| VAD-Tiny | 1.50 | 1.00 | 4.50 | 2.33 | 2.00 |" + " 0.00 |" * 5 + " 2 |"


def test_vad_table_leaves_out_a_collision_measured_the_other_way():
    """A report from before VAD's collision holds VAD-protocol rows with the exact one (and no
    "collision" key): the VAD table must not show those as VAD's."""
    old = {"L2_1s": 1.0, "L2_2s": 2.0, "L2_3s": 3.0, "L2_avg": 2.0, "L2_all": 3.0, "col_1s": 0.5,
           "col_2s": 1.0, "col_3s": 2.0, "col_avg": 1.17, "col_all": 2.0, "frames": 9,
           "protocol": "vad"}  # fmt: skip
    line = metric_table({"old": old}, "vad").strip().splitlines()[2]
    assert line == "| old | 1.00 | 2.00 | 3.00 | 2.00 |" + " n/a |" * 4 + " 9 |"
    assert "| 0.50 |" in metric_table({"old": old | {"protocol": "standard"}}, "standard")
