"""A nuScenes scene's keyframes as a camera rig sends them, for the load tests.

``python -m model.nuscenes frames --dataroot D --version V --split val --scene NAME --out DIR``
writes ``DIR/frame<k>/<CAM>.jpg`` (the dataroot's own camera JPEGs, byte for byte: their size and
entropy are what the service's decoder meets on the road) and ``meta.json`` (the command by VAD's
rule and the ego status, as ``convert`` computes them), the layout of the load tests' frame cache,
so ``python -m loadtest compare --frames-dir DIR`` sends real frames instead of world renders.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from model.nuscenes.convert import Converter, reference_frame
from model.nuscenes.devkit import DatasetError
from model.nuscenes.ego import can_bus_status, ego_labels
from model.world.camera import CAMERAS
from model.world.classes import COMMANDS

KEYFRAMES = 10  # what the load tests send in a loop (loadtest/frames.py)


def scene_index(conv: Converter, scene: str) -> int:
    """The split's scene named ``scene`` (or given by its position in the split)."""
    names = [s["name"] for s in conv.scenes]
    if scene in names:
        return names.index(scene)
    if scene.isdecimal() and int(scene) < len(names):
        return int(scene)
    shown = ", ".join(names[:5]) + (", ..." if len(names) > 5 else "")
    split = f"{conv.cfg.version} {conv.cfg.split}"
    raise DatasetError(f"no scene {scene!r} in {split} ({len(names)} scenes: {shown})")


def write_keyframes(conv: Converter, index: int, out: Path, start: int = 0) -> list[dict]:
    """KEYFRAMES keyframes of scene ``index`` from keyframe ``start`` into ``out``; returns their metas."""
    nusc, scene = conv.nusc, conv.scenes[index]
    samples, tok = [], scene["first_sample_token"]
    while tok:
        samples.append(nusc.get("sample", tok))
        tok = samples[-1]["next"]
    if start < 0 or start + KEYFRAMES > len(samples):
        raise DatasetError(
            f"scene {scene['name']} has {len(samples)} keyframes: keyframes {start}..{start + KEYFRAMES - 1} "
            f"do not fit (--start 0..{max(len(samples) - KEYFRAMES, 0)})"
        )
    frames = [reference_frame(nusc, s) for s in samples]
    times = np.array([s["timestamp"] for s in samples], dtype=np.int64)
    can = can_bus_status(conv.can, scene["name"], times) if conv.can is not None else None
    metas = []
    for k in range(KEYFRAMES):
        i = start + k
        folder = out / f"frame{k}"
        folder.mkdir(parents=True, exist_ok=True)
        for cam in CAMERAS:
            if cam not in samples[i]["data"]:
                raise DatasetError(f"sample {samples[i]['token']} has no {cam} image")
            src = Path(nusc.dataroot) / nusc.get("sample_data", samples[i]["data"][cam])["filename"]
            if not src.is_file():
                raise DatasetError(f"missing image {src}")
            shutil.copyfile(src, folder / f"{cam}.jpg")
        ego = ego_labels(frames, times, i)
        status = can[i] if can is not None else ego["ego_status"]
        meta = {"command": COMMANDS[int(ego["command"])], "ego_status": [round(float(v), 4) for v in status],
                "stream_id": scene["name"]}  # fmt: skip
        (folder / "meta.json").write_text(json.dumps(meta) + "\n")
        metas.append(meta)
    return metas
