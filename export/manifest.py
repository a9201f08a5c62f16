"""``manifest.json`` of a model folder (DESIGN §7): what a server needs to know before loading it."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from export.graph import input_names, output_names
from model.planner import Planner
from model.world.camera import CAMERAS
from model.world.classes import AGENT_CLASSES, COMMANDS, MAP_CLASSES

MANIFEST = "manifest.json"
_DTYPES = {"images": "uint8", "command": "int64"}


def sha256(path: str | Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def tensor_specs(planner: Planner) -> tuple[list[dict], list[dict]]:
    """Input and output specs: name, dtype, shape with "batch" for the dynamic axis."""
    cfg = planner.cfg
    h, w = cfg.image_size
    nx, ny = cfg.bev_size
    qa, qm, t = cfg.agent_queries, cfg.map_queries, cfg.waypoints
    shapes = {
        "images": [6, 3, h, w], "ego2img": [6, 4, 4], "command": [], "ego_status": [3],
        "prev_bev": list(planner.state_shape), "has_prev": [],
        "trajectory": [t, 2], "trajectories": [cfg.modes, t, 2], "bev": list(planner.state_shape),
        "agent_logits": [qa, len(AGENT_CLASSES)], "agent_boxes": [qa, 8], "agent_vel": [qa, 2],
        "agent_future": [qa, t, 2], "map_logits": [qm, len(MAP_CLASSES)],
        "map_points": [qm, cfg.map_points, 2], "ego_motion": [2],
    }  # fmt: skip

    def spec(name: str) -> dict:
        return {"name": name, "dtype": _DTYPES.get(name, "float32"), "shape": ["batch", *shapes[name]]}

    return [spec(n) for n in input_names(planner)], [spec(n) for n in output_names(planner)]


def build_manifest(
    planner: Planner, folder: Path, files: list[str], state: dict, evaluation: dict | None
) -> dict:
    """The manifest of ``folder``, hashing ``files`` (relative to it) as they are now."""
    cfg = planner.cfg
    inputs, outputs = tensor_specs(planner)
    hashes = {name: sha256(folder / name) for name in files}
    return {
        "name": cfg.name,
        "version": f"{cfg.name}-step{state.get('step', 0)}-{hashes['planner.onnx'][:8]}",
        "config": cfg.to_dict(),
        "cameras": list(CAMERAS),
        "image_size": list(cfg.image_size),
        "commands": list(COMMANDS),
        "agent_classes": list(AGENT_CLASSES),
        "map_classes": list(MAP_CLASSES),
        "uses_ego_status": cfg.use_ego_status,
        "temporal": cfg.temporal,
        "waypoint_times_s": [0.5 * (k + 1) for k in range(cfg.waypoints)],
        "inputs": inputs,
        "outputs": outputs,
        "files": hashes,
        "training": {"step": state.get("step"), "args": state.get("args", {})},
        "evaluation": evaluation,
    }


def write_manifest(folder: Path, manifest: dict) -> Path:
    path = Path(folder) / MANIFEST
    path.write_text(json.dumps(manifest, indent=1) + "\n")
    return path
