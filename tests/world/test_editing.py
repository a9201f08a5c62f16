"""Scene editing's rules on hand-made labels: an added car stands on the expert's path and the
edited plan stops short of it; a removed agent is clear of the path, the plan is kept, and the QA
counts what is left."""

import numpy as np
import pytest

from model.world.classes import CAR, EGO_LENGTH, EGO_REAR_OVERHANG, PEDESTRIAN
from model.world.editing import ADD, REMOVE, STOP_GAP, add_car, arc_lengths, edit_scene, remove_agent


def labels(speed: float = 5.0, agents=()):
    t = 0.5 * np.arange(1, 7)
    boxes = np.zeros((4, 7), np.float32)
    cls = np.zeros(4, np.int64)
    mask = np.zeros(4, bool)
    for k, (x, y, c) in enumerate(agents):
        boxes[k] = (x, y, 0.8, 4.4, 1.8, 1.5, 0.0)
        cls[k], mask[k] = c, True
    return {"ego_future": np.stack([speed * t, 0 * t], -1).astype(np.float32),
            "ego_future_mask": np.ones(6, bool), "agent_boxes": boxes, "agent_cls": cls,
            "agent_mask": mask}  # fmt: skip


def test_an_added_car_blocks_the_path_and_the_plan_stops_behind_it():
    lab = labels(speed=8.0)  # 24 m in 3 s
    for seed in range(20):
        e = add_car(lab, np.random.default_rng(seed))
        assert e.kind == ADD and e.cls == CAR
        x, y, length = e.box[0], e.box[1], e.box[3]
        assert abs(y) < 1e-6 and x > 0  # on the straight path ahead
        front = e.ego_future[:, 0].max() + EGO_LENGTH - EGO_REAR_OVERHANG
        assert front <= x - length / 2 - STOP_GAP + 1e-4  # stops short, with the gap
        assert (np.diff(np.concatenate([[0], e.ego_future[:, 0]])) >= -1e-6).all()  # never backs up
        assert e.question.endswith("?") and e.answer.startswith("Yes")


def test_no_car_is_added_in_front_of_an_ego_at_rest():
    assert add_car(labels(speed=0.0), np.random.default_rng(0)) is None


def test_a_removed_agent_is_clear_of_the_path_and_the_plan_is_kept():
    lab = labels(agents=[(10.0, 0.5, CAR), (12.0, 8.0, CAR), (5.0, -9.0, PEDESTRIAN), (40.0, 20.0, CAR)])
    seen = set()
    for seed in range(30):
        e = remove_agent(lab, np.random.default_rng(seed))
        assert e.kind == REMOVE and e.agent != 0  # the car on the path is never the one removed
        seen.add(e.agent)
        np.testing.assert_array_equal(e.ego_future, lab["ego_future"])
        if e.agent == 1:  # two cars within 30 m (rows 0, 1), one left; row 3 is 44.7 m away
            assert e.answer == "1." and "car" in e.question
        if e.agent == 2:
            assert e.answer == "0." and "pedestrian" in e.question
    assert seen == {1, 2, 3}


def test_edit_scene_falls_back_to_the_edit_that_applies():
    at_rest_alone = labels(speed=0.0)
    assert edit_scene(at_rest_alone, np.random.default_rng(0)) is None
    moving_alone = labels(speed=6.0)
    kinds = {edit_scene(moving_alone, np.random.default_rng(s)).kind for s in range(10)}
    assert kinds == {ADD}


def test_arc_lengths():
    assert arc_lengths(np.array([[3.0, 4.0], [3.0, 8.0]])) == pytest.approx([5.0, 9.0])


def test_point_at_walks_the_path_and_extends_its_last_real_step():
    from model.world.editing import point_at

    path = np.array([[2.0, 0.0], [2.0, 2.0], [2.0, 2.0]])  # forward, left turn, then at rest
    (x, y), yaw = point_at(path, 3.0)
    assert (x, y) == pytest.approx((2.0, 1.0)) and yaw == pytest.approx(np.pi / 2)
    (x, y), yaw = point_at(path, 6.0)  # past the end: on along the left step, not the rest
    assert (x, y) == pytest.approx((2.0, 4.0)) and yaw == pytest.approx(np.pi / 2)


def test_point_at_past_the_last_real_step_but_short_of_the_end():
    from model.world.editing import point_at, stop_short

    path = np.array([[2.0, 0.0], [4.0, 0.0], [4.03, 0.0], [4.06, 0.0]])  # creeping 3 cm steps at the end
    (x, _), _ = point_at(path, 4.05)
    assert 4.0 <= x <= 4.06
    assert stop_short(path, 4.05)[:, 0].max() <= 4.06
