"""What a user with a partial or wrong dataroot sees: a clear message and a non-zero exit."""

import json
import shutil

import pytest

from model.nuscenes.__main__ import main as nuscenes_cli

from .conftest import DEVKIT, SKIP

pytest.importorskip(DEVKIT, reason=SKIP)


def convert(root, out, version="v1.0-trainval", *extra):
    return nuscenes_cli(["convert", "--dataroot", str(root), "--version", version, "--split", "val",
                         "--out", str(out), "--image-size", "32x48", *extra])  # fmt: skip


@pytest.fixture
def copy(val_root, tmp_path):
    """A private copy of the exported dataroot, to break."""
    root = tmp_path / "nusc"
    shutil.copytree(val_root, root)
    return root


def test_missing_dataroot(tmp_path, capsys):
    assert convert(tmp_path / "nowhere", tmp_path / "out") == 2
    assert "does not exist" in capsys.readouterr().err


def test_wrong_version(val_root, tmp_path, capsys):
    assert convert(val_root, tmp_path / "out", "v1.0-mini") == 2
    err = capsys.readouterr().err
    assert "no v1.0-mini tables" in err and "--version v1.0-trainval" in err
    assert convert(val_root, tmp_path / "out", "v2.0") == 2
    assert "unknown version" in capsys.readouterr().err


def test_missing_table(copy, tmp_path, capsys):
    (copy / "v1.0-trainval" / "sample_annotation.json").unlink()
    assert convert(copy, tmp_path / "out") == 2
    assert "sample_annotation" in capsys.readouterr().err


def test_corrupt_table(copy, tmp_path, capsys):
    (copy / "v1.0-trainval" / "ego_pose.json").write_text('[{"token": ')
    assert convert(copy, tmp_path / "out") == 2
    assert "ego_pose.json is unreadable" in capsys.readouterr().err


def test_unreadable_image(copy, tmp_path, capsys):
    sd = json.loads((copy / "v1.0-trainval" / "sample_data.json").read_text())
    victim = copy / sd[7]["filename"]
    victim.write_bytes(b"not a jpeg")
    assert convert(copy, tmp_path / "out") == 2
    err = capsys.readouterr().err
    assert "unreadable image" in err and victim.name in err
    assert not (tmp_path / "out" / "val" / "index.json").exists()  # nothing half-written claims to be whole


def test_missing_map_expansion(copy, tmp_path, capsys):
    (copy / "maps" / "expansion" / "boston-seaport.json").unlink()
    assert convert(copy, tmp_path / "out") == 2
    assert "map expansion" in capsys.readouterr().err


def test_unknown_tag_file(val_root, tmp_path, capsys):
    tags = tmp_path / "tags.json"
    tags.write_text(json.dumps({"parking": ["scene-0003"]}))
    assert convert(val_root, tmp_path / "out", "v1.0-trainval", "--tags", str(tags)) == 2
    assert "unknown tag(s) parking" in capsys.readouterr().err


def test_export_needs_enough_scenes(world, tmp_path, capsys):
    from model.world.__main__ import main as world_cli

    args = ["export-nuscenes", "--data", str(world), "--split", "val", "--scenes", "9", "--out",
            str(tmp_path)]  # fmt: skip
    assert world_cli(args) == 2
    assert "hold 3 complete scenes" in capsys.readouterr().err
