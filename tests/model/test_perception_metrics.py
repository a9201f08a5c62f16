"""The perception meter: a perfect prediction scores 1 and 0 m, a displaced one does not."""

import numpy as np

from model.perception_metrics import PerceptionMeter

BIG = 20.0


def frame():
    kerb = np.stack([np.linspace(-20, 20, 20), np.full(20, 3.0)], -1)
    labels = {
        "agent_mask": np.array([True, True, False]),
        "agent_boxes": np.array([[5, 1, 0, 4, 2, 1.5, 0], [-8, -3, 0, 0.6, 0.6, 1.7, 1], [0] * 7], float),
        "agent_cls": np.array([0, 3, 0]),
        "map_mask": np.array([True, False]),
        "map_points": np.stack([kerb, np.zeros((20, 2))]),
        "map_cls": np.array([2, 0]),
    }
    out = {
        "agent_logits": np.full((3, 6), -BIG), "agent_boxes": np.zeros((3, 8)), "agent_vel": np.zeros((3, 2)),
        "agent_future": np.zeros((3, 6, 2)), "map_logits": np.full((2, 3), -BIG),
        "map_points": labels["map_points"].copy(),
    }  # fmt: skip
    for q, (box, cls) in enumerate(zip(labels["agent_boxes"][:2], labels["agent_cls"][:2], strict=True)):
        out["agent_logits"][q, cls] = BIG
        out["agent_boxes"][q, :2] = box[:2]
        out["agent_boxes"][q, 3:6] = np.log(box[3:6])
        out["agent_boxes"][q, 7] = 1.0
    out["map_logits"][0, 2] = BIG
    return out, labels


def test_perfect_and_displaced():
    out, labels = frame()
    meter = PerceptionMeter()
    meter.add(out, labels)
    s = meter.summary()
    assert s["agent_precision"] == s["agent_recall"] == 1.0 and s["agents"] == 2
    assert s["map_chamfer_m"] < 1e-9 and s["map_recall"] == 1.0

    out["agent_boxes"][0, :2] += 3.0  # beyond 2 m
    out["agent_logits"][1] = -BIG  # missed
    out["map_points"][0, :, 1] += 1.0
    meter = PerceptionMeter()
    meter.add(out, labels)
    s = meter.summary()
    assert s["agent_precision"] == 0.0 and s["agent_recall"] == 0.0 and s["agent_detections"] == 1
    assert abs(s["map_chamfer_m"] - 1.0) < 0.05 and s["map_recall"] == 1.0


def test_nothing_predicted_is_undefined_not_nan():
    """Blank cameras can leave no element above the score: the scores are None (null in JSON,
    which has no NaN), and recall is still a number."""
    out, labels = frame()
    out["agent_logits"][:] = -BIG
    out["map_logits"][:] = -BIG
    meter = PerceptionMeter()
    meter.add(out, labels)
    s = meter.summary()
    assert s["agent_precision"] is None and s["map_chamfer_m"] is None
    assert s["agent_recall"] == 0.0 and s["map_recall"] == 0.0


def test_per_class_precision_and_recall():
    """The car is found; the pedestrian is detected as a cyclist: a false cyclist and a missed
    pedestrian, while the totals keep counting over every class."""
    out, labels = frame()
    out["agent_logits"][1] = -BIG
    out["agent_logits"][1, 4] = BIG  # cyclist, at the pedestrian's centre
    meter = PerceptionMeter()
    meter.add(out, labels)
    s = meter.summary()
    per = s["per_class"]
    assert list(per) == ["car", "truck", "bus", "pedestrian", "cyclist", "barrier"]
    assert per["car"] == {"precision": 1.0, "recall": 1.0, "detections": 1, "agents": 1}
    assert per["pedestrian"] == {"precision": None, "recall": 0.0, "detections": 0, "agents": 1}
    assert per["cyclist"] == {"precision": 0.0, "recall": None, "detections": 1, "agents": 0}
    assert per["truck"]["precision"] is None and per["truck"]["recall"] is None
    assert s["agent_precision"] == s["agent_recall"] == 0.5 and (s["agent_detections"], s["agents"]) == (2, 2)


def over_scenes(named: bool) -> PerceptionMeter:
    """Ten scenes of two frames, the pedestrian missed in every other scene; ``named=False`` adds
    the same frames without their scene, each then a scene of its own."""
    meter = PerceptionMeter()
    for scene in range(10):
        for _ in range(2):
            out, labels = frame()
            if scene % 2:
                out["agent_logits"][1] = -BIG
            meter.add(out, labels, scene if named else None)
    return meter


def test_the_agent_scores_carry_intervals_over_scenes():
    """In half of ten scenes the pedestrian is missed. The pooled recall is 3/4 with an interval
    around it that scenes, not frames, make (a scene's two frames move together); a class never
    labelled has none."""
    s = over_scenes(named=True).summary()
    ci = s["intervals"]
    assert s["agent_recall"] == 0.75 and ci["agents"]["recall"][0] < 0.75 < ci["agents"]["recall"][1]
    assert s["per_class"]["pedestrian"]["recall"] == 0.5
    lo, hi = ci["pedestrian"]["recall"]
    assert 0.1 < lo < 0.5 < hi < 0.9
    assert ci["car"]["recall"] == [1.0, 1.0] and ci["car"]["precision"] == [1.0, 1.0]
    assert ci["truck"] == {"precision": None, "recall": None}
    # the same frames each their own scene: twice the independent items, a narrower interval
    lo2, hi2 = over_scenes(named=False).summary()["intervals"]["pedestrian"]["recall"]
    assert hi2 - lo2 < hi - lo
