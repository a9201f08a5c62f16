"""model.scenarios: a report split by the world's scenarios, each with its interval over scenes."""

import json

import numpy as np
import pytest

from model.scenarios import by_scenario, main, markdown


def report(l2_a: list[float], l2_b: list[float], hits_b: list[int]) -> dict:
    n = len(l2_a)

    def frames(l2, hits):
        return {"l2": l2, "exact_hits": hits, "exact_steps": [6] * n, "vad_hits": hits, "vad_steps": [6] * n,
                "reacts": [0] * n}  # fmt: skip

    methods = {"constant velocity": frames(l2_a, [0] * n), "tiny": frames(l2_b, hits_b)}
    scenes = [i // 2 for i in range(n)]
    per_frame = {"scene": scenes, "reaction_split": [0] * n, "subsets": {}, "methods": methods}
    return {"model": "tiny", "split": "val", "per_frame": per_frame}


def test_each_scenario_holds_its_own_frames_only():
    # scenes of two frames; the first 10 scenes cruise, the next 10 follow
    scenario = np.array(["cruise"] * 20 + ["follow"] * 20)
    rng = np.random.default_rng(0)
    cv = list(rng.uniform(0.0, 0.1, 40))
    tiny = [2.0] * 20 + [1.0] * 20
    hits = [0] * 20 + [3] * 20
    t = by_scenario(report(cv, tiny, hits), scenario)
    assert t["cruise"]["frames"] == 20 and t["all"]["frames"] == 40
    assert t["cruise"]["tiny"]["l2"] == pytest.approx((2.0, 2.0, 2.0))
    assert t["follow"]["tiny"]["col"] == pytest.approx((50.0, 50.0, 50.0))
    assert t["all"]["tiny"]["l2"][0] == pytest.approx(1.5)
    low, high = t["all"]["tiny"]["l2"][1:]
    assert 1.0 < low < 1.5 < high < 2.0  # resampled scenes mix the two scenarios
    assert t["cruise"]["constant velocity"]["l2"][0] == pytest.approx(np.mean(cv[:20]))
    text = markdown(t)
    assert "| cruise | 20 |" in text and "| follow | 20 |" in text
    assert "2.00 [2.00, 2.00] / 0.00 [0.00, 0.00]" in text


def test_cli_splits_a_report_of_the_split_and_refuses_another(small_world, tmp_path, capsys):
    from model.world.reader import WorldReader

    reader = WorldReader(str(small_world), "val")
    n = len(reader)
    path = tmp_path / "eval.json"
    path.write_text(json.dumps(report([0.1] * n, [1.0] * n, [0] * n)))
    assert main(["--eval", str(path), "--data", str(small_world), "--markdown", str(tmp_path / "s.md")]) == 0
    names = {m["scenario"] for m in reader.meta}
    text = (tmp_path / "s.md").read_text()
    assert all(f"| {s} |" in text for s in names) and f"| all | {n} |" in text
    path.write_text(json.dumps(report([0.1] * (n + 2), [1.0] * (n + 2), [0] * (n + 2))))
    assert main(["--eval", str(path), "--data", str(small_world)]) == 2
    assert "the report scores" in capsys.readouterr().err
