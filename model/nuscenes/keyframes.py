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

from model.nuscenes.convert import Converter
from model.nuscenes.devkit import DatasetError
from model.world.camera import CAMERAS
from model.world.classes import COMMANDS
from model.world.scenes import FRAMES as KEYFRAMES  # a world scene's length: the load tests loop over it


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
    nusc, scene, track = conv.nusc, conv.scenes[index], conv.track(index)
    samples = track.samples
    if start < 0 or start + KEYFRAMES > len(samples):
        raise DatasetError(
            f"scene {scene['name']} has {len(samples)} keyframes: keyframes {start}..{start + KEYFRAMES - 1} "
            f"do not fit (--start 0..{max(len(samples) - KEYFRAMES, 0)})"
        )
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
        ego = track.ego(i)
        status = [round(float(v), 4) for v in ego["ego_status"]]
        meta = {"command": COMMANDS[int(ego["command"])], "ego_status": status, "stream_id": scene["name"]}
        (folder / "meta.json").write_text(json.dumps(meta) + "\n")
        metas.append(meta)
    return metas
