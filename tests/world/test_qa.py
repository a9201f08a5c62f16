"""Rule-based QA pairs (model/world/qa.py) on hand-built samples: the answers must agree with the labels."""

from __future__ import annotations

import re
import subprocess
import sys

import numpy as np
import pytest

from model.world import qa_templates as tpl
from model.world.camera import CAMERAS, CameraRig, project
from model.world.classes import AGENT_CLASSES, BARRIER, CAR, PEDESTRIAN, TRUCK
from model.world.qa import CATEGORIES, agent_tags, build_scene, ego_behavior, make_qa, region_of
from model.world.qa_phrases import P

T = np.arange(1, 7) * 0.5  # future timestamps
SIZES = {CAR: (4.5, 1.9, 1.6), TRUCK: (7.5, 2.5, 3.2), PEDESTRIAN: (0.6, 0.6, 1.7), BARRIER: (2.0, 0.5, 1.0)}
TAG_RE = re.compile(r"<c(\d+),(CAM_[A-Z_]+),(-?[\d.]+),(-?[\d.]+)>")


def agent(x, y, cls=CAR, vel=(0.0, 0.0), yaw=0.0, future=None, z=None):
    return {"x": x, "y": y, "cls": cls, "vel": vel, "yaw": yaw, "future": future, "z": z}


def make_sample(agents=(), speed=8.0, ego_future=None, n_rows=12, command=2, padding=(), **extra):
    """A sample dict as the world writes it; ``padding`` fills agent_mask=False rows with visible junk."""
    boxes = np.zeros((n_rows, 7), np.float32)
    cls = np.zeros(n_rows, np.int64)
    vel = np.zeros((n_rows, 2), np.float32)
    fut = np.zeros((n_rows, 6, 2), np.float32)
    fmask = np.zeros((n_rows, 6), bool)
    amask = np.zeros(n_rows, bool)
    for i, a in enumerate(agents):
        length, width, height = SIZES.get(a["cls"], (1.8, 0.7, 1.7))
        z = height / 2 if a["z"] is None else a["z"]
        boxes[i] = (a["x"], a["y"], z, length, width, height, a["yaw"])
        cls[i], vel[i], amask[i], fmask[i] = a["cls"], a["vel"], True, True
        fut[i] = (
            a["future"] if a["future"] is not None else np.array([a["x"], a["y"]]) + np.outer(T, a["vel"])
        )
    for j, a in enumerate(padding, start=len(agents)):
        boxes[j] = (a["x"], a["y"], 1.0, 11.0, 2.5, 3.2, 0.0)
        cls[j], vel[j], fut[j], fmask[j] = a["cls"], (5.0, 0.0), 1.0, True
    if ego_future is None:
        ego_future = np.stack([speed * T, np.zeros(6)], 1)
    sample = {
        "command": command,
        "ego_status": np.array([speed, 0.0, 0.0], np.float32),
        "ego_history": np.stack([speed * np.array([-2.0, -1.5, -1.0, -0.5]), np.zeros(4)], 1).astype(
            np.float32
        ),
        "ego_future": np.asarray(ego_future, np.float32),
        "ego_future_mask": np.ones(6, bool),
        "agent_boxes": boxes,
        "agent_cls": cls,
        "agent_vel": vel,
        "agent_future": fut,
        "agent_future_mask": fmask,
        "agent_mask": amask,
        "map_points": np.zeros((2, 20, 2), np.float32),
        "map_cls": np.zeros(2, np.int64),
        "map_mask": np.zeros(2, bool),
        "scenario": "cruise",
        "tags": [],
        "layout": "straight",
    }
    sample.update(extra)
    return sample


def arc(x0, y0, speed, radius, left=True, heading=0.0):
    """Future positions of an agent driving a circle of ``radius`` from (x0, y0)."""
    sign = 1.0 if left else -1.0
    ang = speed * T / radius
    cx, cy = x0 - sign * radius * np.sin(heading), y0 + sign * radius * np.cos(heading)
    phi = heading - sign * np.pi / 2 + sign * ang
    return np.stack([cx + radius * np.cos(phi), cy + radius * np.sin(phi)], 1)


def street():
    """Three objects front left, a pedestrian ahead, a car behind right, nothing elsewhere."""
    return make_sample(
        [
            agent(14.0, 11.0, TRUCK),  # parked, front left
            agent(20.0, 16.0, CAR, vel=(6.0, 0.0)),  # front left, moving
            agent(8.0, 7.0, CAR),  # front left, parked
            agent(25.0, -4.0, PEDESTRIAN),  # front, standing
            agent(-6.0, -10.0, CAR, vel=(9.0, 0.0)),  # back right
        ]
    )


def all_qa(sample, seeds=range(25)):
    return [qa for s in seeds for qa in make_qa(sample, np.random.default_rng(s))]


def row_of(text):
    m = TAG_RE.search(text)
    return int(m.group(1)) - 1


@pytest.mark.parametrize(
    ("deg", "region"),
    [
        (0, "front"),
        (27, "front"),
        (-27, "front"),
        (28, "front left"),
        (82, "front left"),
        (83, "back left"),
        (144, "back left"),
        (146, "back"),
        (180, "back"),
        (-146, "back"),
        (-100, "back right"),
        (-50, "front right"),
    ],
)
def test_region_sectors_follow_camera_yaws(deg, region):
    a = np.deg2rad(deg)
    assert region_of(10 * np.cos(a), 10 * np.sin(a)) == region


def test_tags_point_at_the_projected_centre():
    sample = street()
    tags = agent_tags(sample)
    assert set(tags) == {0, 1, 2, 3, 4}
    cams = {c.name: c for c in CameraRig.build(900, 1600).cameras}
    for row, tag in tags.items():
        k, cam, u, v = TAG_RE.fullmatch(tag).groups()
        assert int(k) == row + 1
        centre = sample["agent_boxes"][row, None, :3].astype(np.float64)
        uv, depth = project(centre, cams[cam].ego2img)
        assert depth[0] > 0 and 0 <= uv[0, 0] < 1600 and 0 <= uv[0, 1] < 900
        assert abs(uv[0, 0] - float(u)) < 0.051 and abs(uv[0, 1] - float(v)) < 0.051
        # of all cameras that see the centre, the tag names the one where it is nearest the image centre
        offs = {}
        for name in CAMERAS:
            p, d = project(centre, cams[name].ego2img)
            if d[0] > 0 and 0 <= p[0, 0] < 1600 and 0 <= p[0, 1] < 900:
                offs[name] = np.hypot(p[0, 0] - 800, p[0, 1] - 450)
        assert cam == min(offs, key=offs.get)
    assert tags[3].split(",")[1] == "CAM_FRONT" and tags[4].split(",")[1] == "CAM_BACK_RIGHT"


def test_nothing_tagged_when_no_camera_sees_an_agent():
    # Centres high above the ego fall above every camera's vertical field of view.
    sample = make_sample([agent(2.0, 1.0, CAR, z=40.0), agent(-1.0, -1.0, PEDESTRIAN, z=35.0)])
    cams = CameraRig.build(900, 1600).cameras
    for row in (0, 1):
        for c in cams:
            uv, d = project(sample["agent_boxes"][row, None, :3].astype(np.float64), c.ego2img)
            assert d[0] <= 0 or not (0 <= uv[0, 0] < 1600 and 0 <= uv[0, 1] < 900)
    assert agent_tags(sample) == {}
    qas = all_qa(sample, range(10))
    assert qas and not any("<c" in qa["question"] + qa["answer"] for qa in qas)


def test_padding_rows_are_never_mentioned():
    sample = make_sample(
        [agent(15.0, 0.0, CAR, vel=(5.0, 0.0))], padding=[agent(10.0, 3.0, 2), agent(-10.0, 0.0, 2)]
    )
    assert set(agent_tags(sample)) == {0}
    scene = build_scene(sample)
    assert scene.rows == [0]
    for qa in all_qa(sample, range(40)):
        text = qa["question"] + qa["answer"]
        assert "<c2," not in text and "<c3," not in text
        # the padding rows are buses: no answer may count or describe one
        assert not re.search(r"(one|two) (moving )?bus|is a bus|bus about", qa["answer"]), qa
        assert "to the back of the ego car" not in qa["answer"] or "no " in qa["answer"].lower()


def test_region_object_counts_match_labels():
    sample = street()
    expected = {
        "front left": ("two cars and one truck",),
        "front": ("one pedestrian",),
        "back right": ("one car",),
        "front right": ("no objects", "free of objects"),
        "back": ("no objects", "free of objects"),
        "back left": ("no objects", "free of objects"),
    }
    seen = set()
    for s in range(60):
        q, a = tpl.region_objects(build_scene(sample), np.random.default_rng(s))
        region = next(r for r in sorted(expected, key=len, reverse=True) if f"the {r} of" in q)
        assert any(e in a for e in expected[region]), (q, a)
        seen.add(region)
    assert len(seen) >= 4


def test_moving_agents_and_counts_within_radius():
    scene = build_scene(street())
    # Front left holds one moving car: asking about vehicles or agents there must say so.
    for s in range(60):
        q, a = tpl.moving_in_region(scene, np.random.default_rng(s))
        if "front left" in q and "pedestrians" not in q:
            assert (
                a == "Yes, there is one moving car to the front left of the ego car." or "one moving car" in a
            )
        if "pedestrians" in q:
            assert a.startswith("No")  # the only pedestrian stands still
    for s in range(40):
        q, a = tpl.count_within(scene, np.random.default_rng(s))
        cls, radius = re.search(r"(?:How many|Count the) (\w+) (?:are )?within (\d+)", q).groups()
        cls = "bus" if cls == "buses" else cls.rstrip("s")
        n = sum(scene.cls[r] == cls and scene.dist[r] <= int(radius) for r in scene.rows)
        assert a.lower().startswith(
            f"there {'is' if n == 1 else 'are'} {tpl._num(n)} "
        ) or a.lower().startswith(tpl._num(n) + " "), (q, a)


def test_class_answers_name_the_labelled_class():
    sample = street()
    scene = build_scene(sample)
    for s in range(30):
        rng = np.random.default_rng(s)
        q, a = tpl.class_of_tag(scene, rng)
        assert a.endswith(f"a {AGENT_CLASSES[sample['agent_cls'][row_of(q)]]}.")
        q, a = tpl.either_or(scene, rng)
        true = AGENT_CLASSES[sample["agent_cls"][row_of(q)]]
        offered = re.search(r"a (\w+(?: sign)?) or a (\w+(?: sign)?)\?", q).groups()
        assert a.endswith(f"a {true}.") and (a.startswith(("Neither", "No")) == (true not in offered))


def test_stopped_and_moving_agents():
    scene = build_scene(street())
    assert scene.motion[0].stopped and scene.motion[0].movement == "remain stopped"
    assert not scene.motion[1].stopped and scene.motion[1].movement == "go straight"
    assert scene.motion[1].trend == "keep a constant speed"
    for s in range(30):
        q, a = tpl.future_state(scene, np.random.default_rng(s))
        assert ("remain stopped" in a or "will not move" in a) == scene.motion[row_of(q)].stopped


@pytest.mark.parametrize("left", [True, False])
def test_turning_direction_of_a_crafted_agent_future(left):
    fut = arc(10.0, -6.0, 6.0, 8.0, left=left)  # 18 m on an 8 m circle: a ~130 degree turn
    sample = make_sample([agent(10.0, -6.0, CAR, vel=(6.0, 0.0), future=fut)])
    m = build_scene(sample).motion[0]
    assert m.movement == ("turn left" if left else "turn right")
    gentle = make_sample(
        [agent(10.0, -6.0, CAR, vel=(6.0, 0.0), future=arc(10.0, -6.0, 6.0, 70.0, left=left))]
    )
    assert build_scene(gentle).motion[0].movement == f"slightly steer to the {'left' if left else 'right'}"
    a = tpl.future_state(build_scene(sample), np.random.default_rng(0))[1]
    assert ("turn left" if left else "turn right") in a


def test_agent_speed_trend_and_direction():
    braking = np.array([10.0, 0.0]) + np.stack([np.where(T < 2, 8 * T - 2 * T**2, 8.0), np.zeros(6)], 1)
    sample = make_sample(
        [
            agent(10.0, 0.0, CAR, vel=(8.0, 0.0), future=braking),  # brakes to a stop, away from ego
            agent(30.0, 3.5, CAR, vel=(-9.0, 0.0), yaw=np.pi),  # oncoming: toward the ego
        ]
    )
    scene = build_scene(sample)
    assert scene.motion[0].trend == "come to a stop" and scene.motion[0].direction == "away from"
    assert scene.motion[1].direction == "toward" and scene.motion[1].trend == "keep a constant speed"


def test_crossing_pedestrian_is_noticed_and_yielded_to():
    stop = np.stack([np.minimum(8 * T - 1.6 * T**2, 10.0), np.zeros(6)], 1)  # 8 -> ~0 m/s in 3 s... almost
    stop[-1, 0] = stop[-2, 0] + 0.1  # the last step is a crawl: the ego ends stopped
    ped = agent(14.0, 4.0, PEDESTRIAN, vel=(0.0, -1.5), yaw=-np.pi / 2)
    sample = make_sample([ped, agent(14.0, 9.0, TRUCK)], ego_future=stop, scenario="pedestrian_crossing")
    scene = build_scene(sample)
    assert scene.crosses[0] and not scene.crosses[1]
    assert scene.corridor[0][1:] == (0, "crossing")
    tag = scene.tags[0]
    for s in range(4):
        answer = tpl.notice_first(scene, np.random.default_rng(s))[1]
        assert re.match(rf"(Firstly|First), notice {re.escape(tag)}\. It is a pedestrian crossing", answer)
    assert tpl.safe_action(scene) == f"Slow down and yield to the pedestrian {tag}."


def test_collision_probabilities_from_time_to_collision():
    sample = make_sample(
        [agent(8.0, 0.0, CAR), agent(30.0, 0.0, CAR), agent(60.0, 0.0, CAR), agent(2.0, 4.0, CAR)], speed=10.0
    )
    scene = build_scene(sample)
    assert [scene.risk_keep[r] for r in range(4)] == ["high", "medium", "low", "low"]
    assert [scene.risk_brake[r] for r in range(4)] == ["high", "low", "low", "low"]
    for s in range(30):
        q, a = tpl.collision_actions(scene, np.random.default_rng(s))
        if row_of(q) == 3:  # level with the ego on its left
            assert "left" in a and "collision" in a


def test_ego_behavior_for_crafted_futures():
    assert ego_behavior(make_sample(speed=12.0)) == ("going straight", "driving fast")
    assert ego_behavior(make_sample(speed=3.0)) == ("going straight", "driving slowly")
    left = arc(0.0, 0.0, 6.0, 10.0, left=True)
    assert ego_behavior(make_sample(speed=6.0, ego_future=left)) == (
        "turning left",
        "driving at a moderate speed",
    )
    right = arc(0.0, 0.0, 5.0, 10.0, left=False)
    assert ego_behavior(make_sample(speed=5.0, ego_future=right))[0] == "turning right"
    drift = np.stack([10.0 * T, 0.4 * T**2], 1)  # 3.6 m to the left over 30 m: a lane change
    assert ego_behavior(make_sample(speed=10.0, ego_future=drift))[0] == "slightly steering to the left"
    assert ego_behavior(make_sample(speed=0.0, ego_future=np.zeros((6, 2)))) == (
        "going straight",
        "not moving",
    )
    back = np.stack([-1.0 * T, np.zeros(6)], 1)
    assert ego_behavior(make_sample(speed=1.0, ego_future=back))[1] == "reversing"
    speeding = np.stack([2.0 * T + 1.5 * T**2, np.zeros(6)], 1)
    assert ego_behavior(make_sample(speed=2.0, ego_future=speeding))[1] == "accelerating"
    braking = np.stack([10.0 * T - 1.5 * T**2, np.zeros(6)], 1)
    assert ego_behavior(make_sample(speed=10.0, ego_future=braking))[1] == "decelerating"


def test_planning_phrases_follow_the_labels():
    three_point = make_sample(
        speed=1.0, ego_future=np.stack([-T, 0.1 * T], 1), tags=["three_point_turn"], layout="dead_end"
    )
    assert tpl.safe_action(build_scene(three_point)).startswith(
        "Perform a three-point turn: the road ends ahead."
    )
    assert tpl.safe_action(build_scene(make_sample(speed=8.0))) == "Keep going at the current speed."
    stopped = make_sample([agent(7.0, 0.0, CAR)], speed=0.0, ego_future=np.zeros((6, 2)))
    scene = build_scene(stopped)
    assert tpl.safe_action(scene) == f"Remain stopped behind {scene.tags[0]}."
    left = make_sample(speed=5.0, ego_future=arc(0.0, 0.0, 5.0, 10.0), layout="cross", command=1)
    assert tpl.safe_action(build_scene(left)).endswith("Turn left at the intersection.")
    overtake = np.stack([8.0 * T, 3.5 * np.sin(np.pi * T / 6.0)], 1)
    slow = make_sample([agent(12.0, 0.0, CAR, vel=(2.0, 0.0))], speed=8.0, ego_future=overtake)
    scene = build_scene(slow)
    assert tpl.safe_action(scene).startswith(f"Overtake {scene.tags[0]} through the oncoming lane")


def test_every_category_present_with_two_to_four_pairs():
    sample = street()
    for s in range(15):
        qas = make_qa(sample, np.random.default_rng(s))
        counts = {c: sum(qa["category"] == c for qa in qas) for c in CATEGORIES}
        assert all(2 <= n <= 4 for n in counts.values()), counts
        assert set(qa["category"] for qa in qas) == set(CATEGORIES)
        keys = {"category", "template", "question", "answer"}
        assert all(set(qa) == keys and qa["question"] and qa["answer"] for qa in qas)
        assert {"Predict the behavior of the ego vehicle.", "Describe the behavior of the ego vehicle."} & {
            qa["question"] for qa in qas
        }


def test_deterministic_for_a_seed_and_varied_across_seeds():
    sample = street()
    assert make_qa(sample, np.random.default_rng(7)) == make_qa(sample, np.random.default_rng(7))
    assert len({str(make_qa(sample, np.random.default_rng(s))) for s in range(5)}) > 1


def test_template_inventory():
    assert all(len(gens) >= 4 for gens in tpl.GENERATORS.values())
    assert all(len(options) >= 2 for key, options in P.items() if key.endswith(".q")), "question paraphrases"
    assert sum(len(options) >= 2 for options in P.values()) == len(P)


def test_random_samples_do_not_break_the_rules():
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = 16
        sample = make_sample(n_rows=n, speed=float(rng.uniform(0, 15)))
        sample["agent_mask"] = rng.random(n) < 0.6
        sample["agent_boxes"][:, :2] = rng.uniform((-30, -15), (30, 15), (n, 2))
        sample["agent_boxes"][:, 2:6] = rng.uniform(0.5, 4.0, (n, 4))
        sample["agent_boxes"][:, 6] = rng.uniform(-np.pi, np.pi, n)
        sample["agent_cls"] = rng.integers(0, len(AGENT_CLASSES), n)
        sample["agent_vel"] = rng.normal(0, 4, (n, 2)).astype(np.float32)
        sample["agent_future"] = sample["agent_boxes"][:, None, :2] + np.cumsum(
            rng.normal(0, 2, (n, 6, 2)), 1
        )
        sample["agent_future_mask"] = rng.random((n, 6)) < 0.8
        sample["ego_future"] = np.cumsum(rng.normal((4, 0), 2, (6, 2)), 0).astype(np.float32)
        sample["ego_future_mask"] = np.arange(6) < rng.integers(0, 7)
        valid = set(np.flatnonzero(sample["agent_mask"]) + 1)
        for qa in make_qa(sample, rng):
            assert qa["category"] in CATEGORIES and qa["answer"]
            for k in re.findall(r"<c(\d+),", qa["question"] + qa["answer"]):
                assert int(k) in valid


def test_import_has_no_side_effects():
    code = "import model.world.qa as q; print(q._ref_ego2img.cache_info().currsize)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "0"


def test_every_template_has_its_own_name():
    from model.world.qa_templates import GENERATORS

    names = [g.__name__ for gens in GENERATORS.values() for g in gens]
    assert len(set(names)) == len(names), names
