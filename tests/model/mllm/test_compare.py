"""model.mllm.compare: two VQA reports, pair by pair, on hand-made per-pair results."""

import json

import numpy as np
import pytest

from model.evaluate_vqa import gains
from model.mllm.compare import Mismatch, compare, main


def report(mllm: list[int], blind: list[int]) -> dict:
    n = len(mllm)
    closed = {"frame": list(range(n)), "scene": [i // 2 for i in range(n)], "template": ["is_moving"] * n,
              "category": ["perception"] * (n - 1) + ["planning"], "mllm": mllm, "blind": blind,
              "majority": [0] * n}  # fmt: skip
    return {"closed": closed, "gain": gains(closed)}


A = report([1, 0, 1, 0, 1, 0, 1, 0, 1], [0, 0, 1, 0, 0, 0, 1, 0, 0])
B = report([1, 1, 1, 1, 1, 0, 1, 0, 0], [0, 0, 1, 0, 0, 0, 1, 0, 1])  # the last, a planning pair, differs


def test_differences_are_paired_and_count_only_perception_and_prediction():
    f = compare(A, B)
    assert f["pairs"] == 8  # the planning pair is left out
    assert f["base"]["seeing"]["mean"] == pytest.approx(50.0) and f["model"]["seeing"][
        "mean"
    ] == pytest.approx(75.0)
    assert f["difference"]["seeing"]["mean"] == pytest.approx(25.0)
    # gains over blind: A 4/8 - 2/8, B 6/8 - 2/8; the reports' own gains say the same
    assert f["base"]["gain_over_blind"]["mean"] == pytest.approx(
        A["gain"]["scene_categories"]["blind"]["gain"]
    )
    assert f["difference"]["gain_over_blind"]["mean"] == pytest.approx(25.0)
    lo, hi = f["difference"]["seeing"]["low"], f["difference"]["seeing"]["high"]
    assert lo <= 25.0 <= hi and hi > lo
    same = compare(A, A)["difference"]["seeing"]
    assert same["mean"] == same["low"] == same["high"] == 0


def test_refuses_reports_it_cannot_line_up(tmp_path, capsys):
    other = json.loads(json.dumps(B))
    other["closed"]["frame"] = list(np.array(other["closed"]["frame"]) + 1)
    with pytest.raises(Mismatch, match="different QA pairs"):
        compare(A, other)
    paths = {}
    for name, r in (("a", A), ("b", B), ("old", {"gain": A["gain"]})):
        paths[name] = tmp_path / f"{name}.json"
        paths[name].write_text(json.dumps(r))
    assert main(["--base", str(paths["a"]), "--model", str(paths["b"])]) == 0
    assert "| seeing accuracy, % |" in capsys.readouterr().out
    assert main(["--base", str(paths["old"]), "--model", str(paths["b"])]) == 2
    assert "no per-pair results" in capsys.readouterr().err
    assert main(["--base", str(tmp_path / "missing.json"), "--model", str(paths["b"])]) == 2
