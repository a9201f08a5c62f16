"""model.odometry_probe: the speed the cameras show, per scenario, on the small world."""

import json

import numpy as np
import pytest

from model.odometry_probe import KEYFRAME_S, main, report
from model.world.reader import WorldReader


def test_report_counts_frames_where_no_motion_matches_as_well(small_world):
    reader = WorldReader(str(small_world), "val")
    idx = np.flatnonzero(reader.prev_index >= 0)[:4]
    true = np.array([[5.0, 0.0], [5.0, 0.0], [0.2, 0.0], [4.0, 0.0]])  # the last three move > 2 m/s but one
    rows = {"index": idx, "true": true, "read": true + np.array([[0.5, 0], [0, 0], [0, 0], [0, 0]]),
            "ncc_true": np.array([0.9, 0.8, 0.9, 0.7]), "ncc_zero": np.array([0.95, 0.5, 0.95, 0.7]),
            "ncc_best": np.array([0.95, 0.8, 0.95, 0.7])}  # fmt: skip
    t = report(rows, reader, {})
    a = t["all"]
    assert a["frames"] == 4 and a["moving"] == 3
    assert a["no_motion_share"] == pytest.approx(2 / 3)  # frames 0 and 3 (a tie counts), not frame 2
    assert a["err_median"] == pytest.approx(0.0) and a["speed"] == pytest.approx(14.2 / 4 / KEYFRAME_S)


def test_cli_reads_every_frame_with_a_previous_one(small_world, checkpoints, tmp_path, capsys):
    reader = WorldReader(str(small_world), "val")
    later = int(np.flatnonzero(reader.prev_index >= 0)[0])
    out = tmp_path / "probe.json"
    data = ["--data", str(small_world)]
    assert main([*data, "--json", str(out), "--picture", str(tmp_path / "g.png"), "--index", str(later)]) == 0
    t = json.loads(out.read_text())
    assert t["all"]["frames"] == int((reader.prev_index >= 0).sum())
    assert sum(r["frames"] for k, r in t.items() if k != "all") == t["all"]["frames"]
    assert (tmp_path / "g.png").stat().st_size > 10_000
    first = int(np.flatnonzero(reader.prev_index < 0)[0])
    assert main([*data, "--picture", str(tmp_path / "h.png"), "--index", str(first)]) == 2
    assert "no previous frame" in capsys.readouterr().err
    # a planner that does not read the ego status cannot be given the odometry's
    assert main([*data, "--status-planner", str(checkpoints["tiny"])]) == 2
    assert "does not read the ego status" in capsys.readouterr().err


def test_a_status_planner_plans_under_each_status(small_world, tmp_path):
    from model.train import main as train

    run = tmp_path / "plus"
    assert train(["--config", "tiny", "--ego-status", "--data", str(small_world), "--out", str(run),
                  "--batch-size", "4", "--workers", "0", "--steps", "2"]) == 0  # fmt: skip
    out = tmp_path / "probe.json"
    plus = str(run / "checkpoint.pt")
    assert main(["--data", str(small_world), "--status-planner", plus, "--json", str(out)]) == 0
    a = json.loads(out.read_text())["all"]
    for k in ("l2 (true)", "l2 (true, no accel.)", "l2 (odometry)"):
        assert np.isfinite(a[k]) and a[k] > 0
    assert a["l2 (true)"] != a["l2 (odometry)"]  # the status reaches the plans
