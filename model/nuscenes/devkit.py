"""Opening a nuScenes dataroot with the devkit, with a clear message for what is missing.

A user with a partial download (a missing table, a wrong ``--version``, maps not unpacked) gets a
``DatasetError`` that names the file and what to do, not the devkit's bare assertion.
"""

from __future__ import annotations

import json
from pathlib import Path

VERSIONS = ("v1.0-mini", "v1.0-trainval")
TABLES = ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose",
          "log", "scene", "sample", "sample_data", "sample_annotation", "map")  # fmt: skip
INSTALL = ("nuscenes-devkit is not installed: `make nuscenes` (it installs the devkit with --no-deps "
           "beside its small dependencies, see the README's nuScenes section)")  # fmt: skip


class DatasetError(RuntimeError):
    """A dataroot the converter cannot read; the message says which file and what to do."""


def split_name(version: str, split: str) -> str:
    """The devkit's name of a split: v1.0-mini calls its halves mini_train and mini_val."""
    return f"mini_{split}" if version == "v1.0-mini" else split


def check_dataroot(dataroot: str | Path, version: str) -> Path:
    """The table folder of ``version`` under ``dataroot``, every table in it readable JSON."""
    root = Path(dataroot)
    if not root.is_dir():
        raise DatasetError(f"dataroot {root} does not exist (give --dataroot the folder holding v1.0-*/)")
    if version not in VERSIONS:
        raise DatasetError(f"unknown version {version!r}: one of {', '.join(VERSIONS)}")
    tables = root / version
    if not tables.is_dir():
        found = sorted(p.name for p in root.glob("v1.0-*") if p.is_dir())
        hint = (
            f"it holds {', '.join(found)}: pass --version {found[0]}"
            if found
            else "it holds no v1.0-* folder"
        )
        raise DatasetError(f"no {version} tables in {root} ({hint})")
    missing = [t for t in TABLES if not (tables / f"{t}.json").is_file()]
    if missing:
        raise DatasetError(f"{tables} lacks the table(s) {', '.join(missing)}: a partial download? "
                           "unpack the metadata archive of this version again")  # fmt: skip
    for t in TABLES:
        try:
            with open(tables / f"{t}.json") as f:
                json.load(f)
        except (OSError, ValueError) as err:
            raise DatasetError(f"table {tables / f'{t}.json'} is unreadable: {err}") from None
    return tables


def load(dataroot: str | Path, version: str):
    """``NuScenes(version, dataroot)`` after ``check_dataroot``; DatasetError for what the devkit rejects."""
    check_dataroot(dataroot, version)
    try:
        from nuscenes.nuscenes import NuScenes
    except ImportError as err:
        raise DatasetError(f"{INSTALL} ({err})") from None
    try:
        return NuScenes(version=version, dataroot=str(dataroot), verbose=False)
    except Exception as err:  # the devkit asserts (a missing map raster) or raises KeyError (a broken link)
        raise DatasetError(f"nuscenes-devkit could not load {dataroot} ({version}): {err!r}") from None


def load_map(dataroot: str | Path, location: str):
    """The devkit's ``NuScenesMap`` of one location, from maps/expansion/<location>.json."""
    path = Path(dataroot) / "maps" / "expansion" / f"{location}.json"
    if not path.is_file():
        raise DatasetError(
            f"{path} not found: unpack the map expansion (v1.3) into {Path(dataroot) / 'maps'}"
        )
    from nuscenes.map_expansion.map_api import NuScenesMap

    try:
        return NuScenesMap(dataroot=str(dataroot), map_name=location)
    except Exception as err:  # an outdated map version, a layer missing, a broken token
        raise DatasetError(f"nuscenes-devkit could not load the map {path}: {err!r}") from None


def split_scenes(nusc, version: str, split: str) -> list[dict]:
    """The scene records of ``split``, in the devkit's official order; those not on disk are left out
    (a v1.0-trainval with only some blobs holds all tables, so the split is the official one)."""
    from nuscenes.utils.splits import create_splits_scenes

    names = create_splits_scenes(verbose=False)[split_name(version, split)]
    by_name = {s["name"]: s for s in nusc.scene}
    scenes = [by_name[n] for n in names if n in by_name]
    if not scenes:
        raise DatasetError(f"none of the {len(names)} scenes of the {split_name(version, split)} split is in "
                           f"the {version} tables")  # fmt: skip
    return scenes
