"""Evaluation: scenes are streamed as served, the tables hold every method, bad input is refused."""

import json

import numpy as np
import pytest
import torch

from model.checkpoint import load_model
from model.evaluate import CV, load_labels, main, predict_planner, scene_chains, subsets
from model.metrics import constant_velocity
from model.world.reader import WorldReader


def test_scene_chains_cover_each_sample_once_in_time_order(small_world):
    reader = WorldReader(small_world, "val")
    chains = scene_chains(reader)
    flat = [i for c in chains for i in c]
    assert sorted(flat) == list(range(len(reader)))
    for chain in chains:
        frames = [reader.meta[i]["frame"] for i in chain]
        scenes = {reader.meta[i]["scene"] for i in chain}
        assert frames == list(range(frames[0], frames[0] + len(chain))) and len(scenes) == 1


def test_streaming_fuses_the_previous_frame(small_world, checkpoints):
    reader = WorldReader(small_world, "val")
    labels = load_labels(reader)
    model, _ = load_model(checkpoints["tiny"])
    streamed = predict_planner(model, reader, labels, batch_size=2)
    chain = scene_chains(reader)[0]
    first, second = chain[0], chain[1]

    def run(i, prev=None):
        s = reader[i]
        images = torch.from_numpy(np.ascontiguousarray(s["images"].transpose(0, 3, 1, 2)))[None]
        e2i = torch.from_numpy(s["ego2img"])[None]
        has = torch.ones(1) if prev is not None else torch.zeros(1)
        with torch.no_grad():
            out = model(images, e2i, torch.tensor([int(s["command"])]), None, prev, has)
            return out["trajectory"][0].numpy(), model.lift_bev(images, e2i)

    t0, state = run(first)
    t1, _ = run(second, state)
    np.testing.assert_allclose(streamed[first], t0, atol=1e-4)
    np.testing.assert_allclose(streamed[second], t1, atol=1e-4)
    assert not np.allclose(run(second)[0], t1, atol=1e-4)  # the previous frame mattered


def test_cli_writes_tables_for_every_subset_and_method(small_world, checkpoints, tmp_path, capsys):
    out = tmp_path / "eval.json"
    args = ["--checkpoint", str(checkpoints["tiny"]), "--data", str(small_world),
            "--ad-mlp", str(checkpoints["ad_mlp"]), "--json", str(out),
            "--markdown", str(tmp_path / "e.md")]  # fmt: skip
    assert main(args) == 0
    report = json.loads(out.read_text())
    assert report["model"] == "tiny" and not report["blank_cameras"]
    assert {"agent_precision", "agent_recall", "map_chamfer_m", "map_recall"} <= set(report["perception"])
    reader = WorldReader(small_world, "val")
    results = report["results"]
    assert results["val"]["samples"] == len(reader)
    for tag, row in results.items():
        if tag == "val less zero-shot":
            assert row["samples"] == len(reader) - len(reader.indices(tag="three_point_turn"))
        elif tag != "val":
            assert row["samples"] == len(reader.indices(tag=tag)) > 0
        for protocol in ("vad", "standard"):
            assert set(row[protocol]) == {CV, "AD-MLP", "tiny"}
    # the constant-velocity row is the metric of the baseline itself
    labels = load_labels(reader)
    cv = constant_velocity(labels["ego_history"], labels["ego_status"])
    valid = labels["ego_future_mask"].all(1)
    err = np.linalg.norm(cv - labels["ego_future"], axis=-1)[valid].mean()
    assert results["val"]["standard"][CV]["L2_all"] == pytest.approx(err)
    assert "| tiny |" in (tmp_path / "e.md").read_text() and "| AD-MLP |" in capsys.readouterr().out
    # the odometry is scored on every frame that had a previous one (all but each scene's first)
    odo = report["odometry"]
    assert odo["frames"] == len(reader) - len(scene_chains(reader))
    assert 0 <= odo["arc_m"]["median"] <= odo["arc_m"]["p90"] and odo["yaw_rad"]["mean"] >= 0

    # per frame: the values every table is summarised from, for intervals and paired differences
    pf = report["per_frame"]
    assert pf["scene"] == [m["scene"] for m in reader.meta]
    assert set(pf["subsets"]) == set(results) - {"val"}  # the whole split is every frame
    assert all(len(pf["subsets"][s]) == results[s]["samples"] for s in pf["subsets"])
    for method, rec in pf["methods"].items():
        l2 = np.array([np.nan if v is None else v for v in rec["l2"]])
        assert len(l2) == len(reader) and np.isnan(l2).sum() == (~valid).sum()
        std, vad = results["val"]["standard"][method], results["val"]["vad"][method]
        assert np.nanmean(l2) == pytest.approx(std["L2_all"], abs=1e-4)
        for name, row in (("exact", std), ("vad", vad)):
            hits, steps = np.array(rec[f"{name}_hits"]), np.array(rec[f"{name}_steps"])
            assert row["collision"] == name
            assert 100 * hits.sum() / steps.sum() == pytest.approx(row["col_all"])
        ci = results["val"]["intervals"][method]
        assert ci["l2"]["low"] <= ci["l2"]["mean"] <= ci["l2"]["high"]
        assert ci["l2"]["mean"] == pytest.approx(std["L2_all"])
        assert ci["col"]["mean"] == pytest.approx(std["col_all"])
        react = results["val"]["reaction"][method]
        assert react["frames"] == sum(pf["reaction_split"])
        if react["frames"]:
            shared = np.array(rec["reacts"])[np.array(pf["reaction_split"], bool)]
            assert react["share"] == pytest.approx(shared.mean())
    assert results["val"]["reaction"][CV]["share"] in (0.0, None)  # constant velocity never slows
    assert sum(results["val"]["scenarios"].values()) == len(reader)
    assert out.read_text().count("\n") < 2000  # the per-frame lists each on one line
    assert {"car", "pedestrian", "barrier"} <= set(report["perception"]["per_class"])
    lo, hi = report["perception"]["intervals"]["agents"]["recall"]  # over the world's scenes
    assert lo <= report["perception"]["agent_recall"] <= hi
    md = (tmp_path / "e.md").read_text()
    assert "Reaction split" in md and "Headline" in md and "vs constant velocity" in md

    blank = tmp_path / "blank.json"
    assert main([*args[:4], "--blank-cameras", "--json", str(blank)]) == 0
    row = json.loads(blank.read_text())["results"]["val"]["standard"]
    assert set(row) == {CV, "tiny (blank cameras)"}
    assert row["tiny (blank cameras)"]["L2_all"] != results["val"]["standard"]["tiny"]["L2_all"]


def test_cli_refuses_bad_input(small_world, checkpoints, tmp_path, capsys):
    base = ["--data", str(small_world)]
    assert main(["--checkpoint", str(tmp_path / "none.pt"), *base]) == 2
    assert main(["--checkpoint", str(checkpoints["ad_mlp"]), *base]) == 2
    assert main(["--checkpoint", str(checkpoints["tiny"]), "--ad-mlp", str(checkpoints["tiny"]), *base]) == 2
    assert main(["--checkpoint", str(checkpoints["tiny"]), "--data", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "no checkpoint" in err and "not a planner" in err and "not an AD-MLP" in err


class _Tagged:
    """A split that is only its frames' tags, as ``subsets`` reads a WorldReader."""

    def __init__(self, *tags: list[str]):
        self.tags = tags

    def __len__(self):
        return len(self.tags)

    def indices(self, tag):
        return np.array([i for i, t in enumerate(self.tags) if tag in t], dtype=np.int64)


def test_subsets_add_the_split_less_its_zero_shot_frames():
    split = _Tagged(["turning"], ["turning"], ["three_point_turn"], ["three_point_turn", "turning"], [])
    groups = subsets(split, "val")
    assert list(groups) == ["val", "turning", "three_point_turn", "val less zero-shot"]
    assert groups["turning"].tolist() == [0, 1, 3]
    assert groups["val less zero-shot"].tolist() == [0, 1, 4]
    assert list(subsets(_Tagged([], ["turning"]), "val")) == ["val", "turning"]  # nothing zero-shot
