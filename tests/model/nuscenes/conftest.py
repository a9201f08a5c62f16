"""A tiny world written in nuScenes' format by ``export-nuscenes`` and converted back by
``python -m model.nuscenes convert``. Every test module here needs nuscenes-devkit and skips
without it (``SKIP``; ``make nuscenes`` installs it: it declares numpy<2, so it goes in --no-deps).
Nothing here imports the devkit, so a run without it collects and skips cleanly."""

from pathlib import Path

import pytest

from model.nuscenes.__main__ import main as nuscenes_cli
from model.world.__main__ import main as world_cli

SIZE = "32x48"
DEVKIT = "nuscenes.map_expansion.map_api"  # the table loader and the map API, both needed
SKIP = "nuscenes-devkit is not installed: `make nuscenes` (it goes in with --no-deps, see README)"


def both_splits(make_world, tmp: Path) -> Path:
    """A dataset folder holding the small world's train (2 scenes) and val (3 scenes) splits."""
    root = tmp / "world"
    root.mkdir()
    for split, num in (("train", 20), ("val", 30)):
        (root / split).symlink_to(make_world(split, num, size=SIZE) / split, target_is_directory=True)
    return root


@pytest.fixture(scope="session")
def world(make_world, tmp_path_factory) -> Path:
    return both_splits(make_world, tmp_path_factory.mktemp("nusc-world"))


@pytest.fixture(scope="session")
def dataroot(world, tmp_path_factory) -> Path:
    """Both splits exported: 2 train and 2 val scenes of 20 samples each."""
    out = tmp_path_factory.mktemp("nuscenes")
    args = ["export-nuscenes", "--data", str(world), "--split", "train", "val", "--scenes", "2",
            "--out", str(out)]  # fmt: skip
    assert world_cli(args) == 0
    return out


@pytest.fixture(scope="session")
def val_root(world, tmp_path_factory) -> Path:
    """The round trip's dataroot: the 3 val scenes (turning at a junction, cruise, a dead end)."""
    out = tmp_path_factory.mktemp("nuscenes-val")
    args = ["export-nuscenes", "--data", str(world), "--split", "val", "--scenes", "3", "--out", str(out)]
    assert world_cli(args) == 0
    return out


@pytest.fixture(scope="session")
def converted_val(val_root, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("converted-val")
    args = ["convert", "--dataroot", str(val_root), "--version", "v1.0-trainval", "--split", "val",
            "--out", str(out), "--image-size", SIZE]  # fmt: skip
    assert nuscenes_cli(args) == 0
    return out
