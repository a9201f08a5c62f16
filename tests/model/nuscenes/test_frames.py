"""``python -m model.nuscenes frames``: a scene's own camera JPEGs and meta, which the load tests
send with ``--frames-dir`` to a real dima-serve instead of world renders."""

import json

import pytest

from loadtest.__main__ import main as loadtest
from model.nuscenes.__main__ import main as nuscenes_cli
from model.world.camera import CAMERAS
from model.world.classes import COMMANDS

from .conftest import DEVKIT, SKIP

pytest.importorskip(DEVKIT, reason=SKIP)


def frames_args(dataroot, out, *extra):
    return ["frames", "--dataroot", str(dataroot), "--version", "v1.0-trainval", "--split", "val",
            "--out", str(out), *extra]  # fmt: skip


def test_frames_are_the_dataroots_jpegs_and_the_load_test_sends_them(dataroot, model_repo, tmp_path):
    frames = tmp_path / "frames"
    assert nuscenes_cli(frames_args(dataroot, frames, "--scene", "1", "--start", "2")) == 0
    metas = [json.loads((frames / f"frame{k}" / "meta.json").read_text()) for k in range(10)]
    scene = metas[0]["stream_id"]
    assert {m["stream_id"] for m in metas} == {scene}
    assert all(m["command"] in COMMANDS and len(m["ego_status"]) == 3 for m in metas)
    for cam in CAMERAS:  # byte for byte the dataroot's files, keyframes 2..11 of the scene, in order
        files = sorted((dataroot / "samples" / cam).glob(f"{scene}__{cam}__*.jpg"),
                       key=lambda p: int(p.stem.rsplit("__", 1)[1]))  # fmt: skip
        for k in range(10):
            assert (frames / f"frame{k}" / f"{cam}.jpg").read_bytes() == files[2 + k].read_bytes()
    out = tmp_path / "report"
    args = ["compare", "--smoke", "--models", "tiny", "--model-dir", str(model_repo), "--threads", "1",
            "--frames-dir", str(frames), "--out", str(out)]  # fmt: skip
    assert loadtest(args) == 0
    results = json.loads((out / "results.json").read_text())
    assert str(frames) in results["models"]["tiny"]["frames"]
    for run in results["models"]["tiny"]["runs"]:
        assert run["ok"] > 0 and run["errors"] == {}, run


def test_frames_refuses_a_missing_scene_or_keyframes_past_its_end(dataroot, tmp_path, capsys):
    assert nuscenes_cli(frames_args(dataroot, tmp_path / "a", "--scene", "scene-none")) == 2
    assert "no scene 'scene-none'" in capsys.readouterr().err
    assert nuscenes_cli(frames_args(dataroot, tmp_path / "b", "--scene", "0", "--start", "999")) == 2
    assert "do not fit" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_the_load_test_refuses_an_incomplete_frames_dir(tmp_path, capsys):
    (tmp_path / "frame0").mkdir()
    with pytest.raises(SystemExit) as exit_:
        loadtest(["compare", "--smoke", "--frames-dir", str(tmp_path), "--out", str(tmp_path / "r")])
    assert exit_.value.code == 2 and "needs frame0..frame9" in capsys.readouterr().err
