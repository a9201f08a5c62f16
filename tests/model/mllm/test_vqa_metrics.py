import numpy as np
import pytest

from model.bootstrap import scene_bootstrap
from model.mllm.answers import closed_value
from model.mllm.metrics import exact_match, tag_match, text_scores, vqa_scores


@pytest.mark.parametrize(
    ("template", "answer", "value"),
    [
        ("class_of_tag", "<c3,CAM_FRONT,800.0,450.0> is a truck.", "truck"),
        ("either_or", "Neither; it is a barrier.", "barrier"),
        ("count_within", "There are two cars within 20 m of the ego vehicle.", "2"),
        ("count_within", "No pedestrians are within 10 metres of the ego car.", "0"),
        ("location_of_tag", "It is to the back left of the ego car, about 12 m away.", "back left"),
        (
            "location_of_tag",
            "<c1,CAM_FRONT_LEFT,1.0,2.0> is about 8 m to the front of the ego vehicle.",
            "front",
        ),
        ("is_moving", "It is standing still.", "no"),
        ("is_moving", "It is moving at roughly 4 m/s.", "yes"),
        ("crosses_path", "No, it will not cut across the ego vehicle's path.", "no"),
        ("risk_brake", "The probability of colliding with <c2,CAM_BACK,1.0,2.0> is high.", "high"),
        ("steering", "It is slightly steering to the left.", "steering to the left"),
        ("region_objects", "There is one car to the front of the ego car.", None),  # open
    ],
)
def test_closed_values(template, answer, value):
    assert closed_value(template, answer) == value


def test_exact_match_ignores_paraphrase_but_not_facts():
    templates = ["is_moving", "is_moving", "count_within", "region_objects"]
    preds = [
        "It is standing still.",
        "It is moving at roughly 3 m/s.",
        "There is one car within 10 m of the ego vehicle.",
        "anything",
    ]
    refs = [
        "<c1,CAM_FRONT,1.0,1.0> is stationary.",
        "It is standing still.",
        "One car is within 10 metres of the ego car.",
        "There are no objects.",
    ]
    assert exact_match(templates, preds, refs) == {"is_moving": [True, False], "count_within": [True]}


def test_tag_match_needs_camera_and_radius():
    ref = "Notice <c1,CAM_FRONT,800.0,450.0> and <c2,CAM_BACK,100.0,100.0>."
    assert tag_match("<c9,CAM_FRONT,830.0,470.0>", ref) == (1, 1, 1, 2)  # 36 px away, same camera
    assert tag_match("<c1,CAM_FRONT_LEFT,800.0,450.0>", ref) == (0, 1, 0, 2)  # wrong camera
    assert tag_match("<c1,CAM_FRONT,900.0,450.0>", ref) == (0, 1, 0, 2)  # 100 px off


def test_text_scores_perfect_and_wrong():
    refs = [
        "The ego vehicle is going straight and driving slowly.",
        "There are no objects to the back of the ego car.",
    ]
    same = text_scores(refs, refs)
    assert same["bleu4"] == pytest.approx(100.0) and same["rougeL"] == pytest.approx(100.0)
    wrong = text_scores(["banana " * 5, "quartz " * 5], refs)
    assert wrong["bleu4"] < 5 and wrong["rougeL"] < 5 and wrong["cider"] < same["cider"]


def test_vqa_scores_per_category():
    records = [
        {"category": "perception", "template": "is_moving", "answer": "It is standing still."},
        {
            "category": "behavior",
            "template": "reversing",
            "answer": "No, it is not reversing; it is driving fast.",
        },
    ]
    records[0]["prediction"] = "It is stationary."
    records[1]["prediction"] = "Yes, it is moving backwards."
    s = vqa_scores(records)
    assert s["categories"]["perception"]["closed_acc"] == 100.0
    assert s["categories"]["behavior"]["closed_acc"] == 0.0
    assert s["categories"]["all"]["closed_acc"] == 50.0


def test_scene_bootstrap_resamples_scenes():
    values = np.array([1.0] * 10 + [0.0] * 10)
    scenes = np.repeat(np.arange(4), 5)  # two all-right scenes, two all-wrong
    mean, lo, hi = scene_bootstrap(values, scenes)
    assert mean == 0.5 and 0.0 <= lo < 0.5 < hi <= 1.0
    assert scene_bootstrap(np.ones(8), np.arange(8))[1:] == (1.0, 1.0)
