"""model.compare on hand-made reports: a model against itself changes nothing and makes no claim;
a model 20% better on every frame is 20% lower with an interval that excludes zero."""

import json

import numpy as np
import pytest

from model.compare import compare, main


def report(name: str, l2: list[float], hits: list[int]) -> dict:
    n = len(l2)
    frames = {"l2": l2, "exact_hits": hits, "exact_steps": [6] * n, "vad_hits": hits, "vad_steps": [6] * n,
              "reacts": [1, 0] * (n // 2)}  # fmt: skip
    results = {"val": {}, "three_point_turn": {}, "val less zero-shot": {}}
    return {"model": name, "split": "val", "results": results,
            "per_frame": {"scene": [i // 2 for i in range(n)], "reaction_split": [1, 0] * (n // 2),
                          "subsets": {"three_point_turn": list(range(n // 2)),
                                      "val less zero-shot": list(range(n // 2, n))},
                          "methods": {"constant velocity": frames, name: frames}}}  # fmt: skip


def test_a_model_against_itself_makes_no_claim():
    rng = np.random.default_rng(0)
    r = report("tiny", list(rng.uniform(0.5, 2, 40)), list(rng.integers(0, 3, 40)))
    c = compare(r, r)
    row = c["val less zero-shot"]
    assert row["l2"]["rel"] == 0 and row["l2"]["low"] == 0 and row["l2"]["high"] == 0
    assert row["frames"] == 20 and row["reaction"]["frames"] == 10


def test_a_uniformly_better_model_is_lower_with_an_interval_off_zero(tmp_path):
    rng = np.random.default_rng(1)
    l2 = rng.uniform(0.5, 2, 40)
    base, better = report("tiny", list(l2), [1] * 40), report("dima_tiny", list(0.8 * l2), [0, 1] * 20)
    c = compare(base, better)
    for subset in ("val", "val less zero-shot", "three_point_turn"):
        assert c[subset]["l2"]["rel"] == pytest.approx(-20.0)
        assert c[subset]["l2"]["high"] == pytest.approx(-20.0)
        assert c[subset]["exact"]["rel"] == pytest.approx(-50.0)
    (tmp_path / "a.json").write_text(json.dumps(base))
    (tmp_path / "b.json").write_text(json.dumps(better))
    assert main(["--base", str(tmp_path / "a.json"), "--model", str(tmp_path / "b.json")]) == 0
    other = report("base", list(l2[:20]), [1] * 20)
    (tmp_path / "c.json").write_text(json.dumps(other))
    assert (
        main(["--base", str(tmp_path / "a.json"), "--model", str(tmp_path / "c.json")]) == 2
    )  # other frames
