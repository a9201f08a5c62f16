"""The int8 trial runs end to end on a small planner and a small world, and reports what it measured."""

import json
import math
import shutil

import pytest

from export.quantize import INT8, main
from service.models import ModelLoadError, ServedModel


def test_int8_trial_reports_speed_and_plan_quality(model_repo, make_world, tmp_path, capsys):
    folder = tmp_path / "tiny"  # a copy: the trial writes into the folder it reads
    shutil.copytree(model_repo / "tiny", folder)  # exported once a session (tests/conftest.py)
    shutil.copy(model_repo / "tiny.pt", folder / "checkpoint.pt")
    data = tmp_path / "world"
    data.mkdir()
    for split in ("train", "val"):
        (data / split).symlink_to(make_world(split, 8, seed=3) / split)
    args = ["--model", str(folder), "--data", str(data), "--calib", "4", "--frames", "6", "--runs", "3",
            "--threads", "1"]  # fmt: skip
    assert main(args) == 0
    report = json.loads((folder / "quantize.json").read_text())
    assert report["quality"]["frames"] == 6
    for name in ("float", "int8"):
        assert report["latency_ms"][name] > 0 and math.isfinite(report["quality"][name]["l2_ave_all"])
    assert report["quality"]["max_waypoint_change_m"] >= 0
    assert (folder / INT8).is_file() == report["kept"]
    manifest = json.loads((folder / "manifest.json").read_text())
    assert (INT8 in manifest["files"]) == report["kept"]
    if report["kept"]:  # the service serves it on request, checked against the manifest
        served = ServedModel(folder, threads=1, int8=True)
        assert served.version.endswith("-int8")
    else:
        with pytest.raises(ModelLoadError, match="make quantize-tiny"):
            ServedModel(folder, threads=1, int8=True)
    assert "L2 Ave_all over 6 val frames" in capsys.readouterr().out


def test_refuses_a_folder_without_a_checkpoint(tmp_path, capsys):
    assert main(["--model", str(tmp_path), "--data", str(tmp_path)]) == 2
    assert "needs checkpoint.pt" in capsys.readouterr().err
