"""The class probe decodes each class on its own: a pedestrian the argmax decoding loses to a
higher car score is found at a low enough threshold, a far detection is no hit, and every
threshold counts the labelled agents once."""

import json

import numpy as np

from model.class_probe import ClassProbe, localisation_table, table
from model.perception_metrics import PerceptionMeter
from model.world.classes import AGENT_CLASSES

PED, CAR = AGENT_CLASSES.index("pedestrian"), AGENT_CLASSES.index("car")


def logit(p: float) -> float:
    return float(np.log(p / (1 - p)))


def frame():
    """Two queries: one on the pedestrian (car 0.4, pedestrian 0.25), one 5 m from anything."""
    logits = np.full((2, len(AGENT_CLASSES)), logit(0.01), np.float32)
    logits[0, CAR], logits[0, PED] = logit(0.4), logit(0.25)
    logits[1, PED] = logit(0.6)
    boxes = np.zeros((2, 8), np.float32)
    boxes[0, :2], boxes[1, :2] = (10.0, 1.0), (20.0, 5.0)
    labels = {"agent_mask": np.array([1, 0], np.float32), "agent_cls": np.array([PED, CAR]),
              "agent_boxes": np.array([[10.5, 1.0] + [0] * 6, [0] * 8], np.float32)}  # fmt: skip
    return {"agent_logits": logits, "agent_boxes": boxes}, labels


def test_a_class_the_argmax_hides_is_found_on_its_own():
    out, labels = frame()
    argmax = PerceptionMeter(threshold=0.3)
    no_map = {"map_logits": np.full((1, 3), -9.0), "map_points": np.zeros((1, 20, 2))}
    heads = out | no_map | {"agent_vel": np.zeros((2, 2)), "agent_future": np.zeros((2, 6, 2))}
    argmax.add(
        heads, labels | {"map_mask": np.zeros(1), "map_points": np.zeros((1, 20, 2)), "map_cls": np.zeros(1)}
    )
    assert argmax.summary()["per_class"]["pedestrian"]["recall"] == 0.0  # decoded as a car

    probe = ClassProbe(thresholds=(0.2, 0.3, 0.5))
    probe.add(out, labels)
    ped = {r["threshold"]: r for r in probe.summary()["pedestrian"]}
    assert ped[0.2]["recall"] == 1.0 and ped[0.2]["detections"] == 2 and ped[0.2]["precision"] == 0.5
    assert ped[0.3]["recall"] == 0.0 and ped[0.3]["detections"] == 1  # only the far one clears 0.3
    assert ped[0.5]["precision"] == 0.0
    car = {r["threshold"]: r for r in probe.summary()["car"]}
    assert car[0.3]["detections"] == 1 and car[0.3]["recall"] is None  # no car labelled
    assert probe.summary()["agents"]["pedestrian"] == 1  # counted once, not per threshold
    assert "| pedestrian | 1 | 0.50 / 1.00 | 0.00 / 0.00 | 0.00 / 0.00 |" in table(probe.summary())


def test_the_localisation_table_asks_whether_any_query_is_there():
    out, labels = frame()  # a pedestrian 10.5 m out with a query 0.5 m from it (pedestrian 0.25)
    probe = ClassProbe()
    probe.add(out, labels)
    ped = probe.summary()["localisation"]["pedestrian"]
    assert [b["agents"] for b in ped] == [0, 1, 0]  # the 10-20 m band
    assert ped[1]["query_near"] == 1.0 and ped[1]["own_at_0.1"] == 1.0 and ped[1]["own_at_0.3"] == 0.0
    assert ped[0]["query_near"] is None  # no agent in the band: undefined, not zero
    labels = labels | {"agent_boxes": labels["agent_boxes"] + np.array([5.0, 0] + [0] * 6, np.float32)}
    far = ClassProbe()
    far.add(out, labels)  # now 15.5 m out, 5 m from the nearest query
    assert far.summary()["localisation"]["pedestrian"][1]["query_near"] == 0.0
    assert "| pedestrian | 0: - / - / - | 1: 1.00 / 1.00 / 0.00 | 0: - / - / - |" in localisation_table(
        probe.summary()
    )


def test_the_command_scores_a_checkpoint_on_a_split(small_world, checkpoints, tmp_path, capsys):
    from model.class_probe import main

    out = tmp_path / "probe.json"
    args = ["--checkpoint", str(checkpoints["tiny"]), "--data", str(small_world), "--json", str(out)]
    assert main(args) == 0
    summary = json.loads(out.read_text())
    assert {"pedestrian", "car", "localisation"} <= set(summary)
    assert "Is a query there?" in capsys.readouterr().out
    assert main([*args[:2], "--data", str(tmp_path / "nowhere")]) == 2
