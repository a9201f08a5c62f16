"""A nuScenes split written as the world's shards: ``OUT/<split>/index.json`` and ``shard-NNNNN.*``.

One sample a nuScenes keyframe, every keyframe of every scene of the split; a shard holds
``scenes_per_shard`` whole scenes, is written under temporary names and renamed when complete, so
an interrupted conversion resumes at the first missing shard. The reference ego frame of a sample
is that of its LIDAR_TOP sample_data (VAD's), or of CAM_FRONT where a dataroot has no lidar.
Ego status comes from the CAN bus expansion where ``DATAROOT/can_bus`` holds it, else from the
poses (``model.nuscenes.ego``).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from model.nuscenes.agents import agent_labels
from model.nuscenes.devkit import DatasetError, load, load_map, split_scenes
from model.nuscenes.drivelm import load_drivelm
from model.nuscenes.ego import can_bus_status, ego_labels
from model.nuscenes.frames import EgoFrame, ego2img, pose_matrix
from model.nuscenes.map import MapLabeller
from model.world.camera import CAMERAS
from model.world.classes import TAGS
from model.world.dataset import ARRAY_KEYS


@dataclass(frozen=True)
class ConvertConfig:
    dataroot: str
    version: str  # v1.0-mini or v1.0-trainval
    split: str  # train or val
    out: str  # the split goes to OUT/<split>/
    image_size: tuple[int, int] = (96, 160)  # H, W per camera, the model's
    drivelm: str | None = None  # DriveLM-nuScenes QA JSON
    tags: str | None = None  # JSON {tag: [scene name, ...]}: the targeted and long-tail splits
    scenes: int | None = None  # the first N scenes of the split only
    scenes_per_shard: int = 10


def read_cameras(nusc, sample: dict, ref: EgoFrame, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The six views in DESIGN §3's order, resized: images uint8 [6, H, W, 3], ego2img float32 [6, 4, 4]."""
    h, w = size
    images, mats = [], []
    for cam in CAMERAS:
        if cam not in sample["data"]:
            raise DatasetError(f"sample {sample['token']} has no {cam} image")
        sd = nusc.get("sample_data", sample["data"][cam])
        path = Path(nusc.dataroot) / sd["filename"]
        try:
            with Image.open(path) as im:
                full = im.convert("RGB")
        except OSError as err:
            raise DatasetError(f"unreadable image {path}: {err}") from None
        images.append(np.asarray(full.resize((w, h), Image.BILINEAR)))
        cs = nusc.get("calibrated_sensor", sd["calibrated_sensor_token"])
        cam_from_ego = np.linalg.inv(pose_matrix(cs["translation"], cs["rotation"]))
        ego_cam = EgoFrame.of(nusc.get("ego_pose", sd["ego_pose_token"]))
        scale = (w / full.width, h / full.height)
        mats.append(ego2img(cs["camera_intrinsic"], cam_from_ego, ego_cam, ref, scale))
    return np.stack(images), np.stack(mats).astype(np.float32)


def reference_frame(nusc, sample: dict) -> EgoFrame:
    channel = "LIDAR_TOP" if "LIDAR_TOP" in sample["data"] else "CAM_FRONT"
    sd = nusc.get("sample_data", sample["data"][channel])
    return EgoFrame.of(nusc.get("ego_pose", sd["ego_pose_token"]))


@dataclass(frozen=True)
class SceneTrack:
    """One scene's keyframes in order, with their ego frames, timestamps and CAN bus status."""

    samples: list[dict]
    frames: list[EgoFrame]
    times: np.ndarray  # int64 [S], microseconds
    can: np.ndarray | None  # [S, 3] where the CAN bus expansion holds the scene

    def ego(self, k: int) -> dict[str, np.ndarray]:
        """``ego_labels`` of keyframe k, with the CAN bus status where there is one."""
        ego = ego_labels(self.frames, self.times, k)
        if self.can is not None:
            ego["ego_status"] = self.can[k]
        return ego


class Converter:
    """Holds the devkit's database, the maps (one labeller per location) and the QA and tag lists."""

    def __init__(self, cfg: ConvertConfig):
        self.cfg = cfg
        self.nusc = load(cfg.dataroot, cfg.version)
        self.scenes = split_scenes(self.nusc, cfg.version, cfg.split)[: cfg.scenes]
        self.maps: dict[str, MapLabeller] = {}
        self.qa = load_drivelm(cfg.drivelm) if cfg.drivelm else {}
        self.tags = _load_tags(cfg.tags) if cfg.tags else {}
        self.can = None
        if (Path(cfg.dataroot) / "can_bus").is_dir():  # the CAN bus expansion, where it is unpacked
            from nuscenes.can_bus.can_bus_api import NuScenesCanBus

            self.can = NuScenesCanBus(dataroot=cfg.dataroot)

    def map_for(self, scene: dict) -> tuple[str, MapLabeller]:
        location = self.nusc.get("log", scene["log_token"])["location"]
        if location not in self.maps:
            self.maps[location] = MapLabeller(load_map(self.cfg.dataroot, location))
        return location, self.maps[location]

    def track(self, index: int) -> SceneTrack:
        """Scene ``index`` of the split, walked from its first keyframe to its last."""
        scene, samples, tok = self.scenes[index], [], self.scenes[index]["first_sample_token"]
        while tok:
            samples.append(self.nusc.get("sample", tok))
            tok = samples[-1]["next"]
        times = np.array([s["timestamp"] for s in samples], dtype=np.int64)
        can = can_bus_status(self.can, scene["name"], times) if self.can is not None else None
        return SceneTrack(samples, [reference_frame(self.nusc, s) for s in samples], times, can)

    def scene_samples(self, index: int) -> list[dict]:
        """Every keyframe of scene ``index`` of the split, as the world's sample dicts."""
        nusc, scene = self.nusc, self.scenes[index]
        location, labeller = self.map_for(scene)
        track = self.track(index)
        samples, frames = track.samples, track.frames
        tokens = [s["token"] for s in samples]
        tags = sorted(t for t, names in self.tags.items() if scene["name"] in names)
        out = []
        for k, sample in enumerate(samples):
            images, mats = read_cameras(nusc, sample, frames[k], self.cfg.image_size)
            ego = track.ego(k)
            out.append({
                "images": images, "ego2img": mats, **ego,
                **agent_labels(nusc, sample, frames[k], tokens),
                **labeller.labels(frames[k]),
                "meta": {"scene": index, "scene_seed": 0, "frame": k, "scenario": "nuscenes",
                         "layout": location, "tags": tags, "critical": False,
                         "qa": self.qa.get(sample["token"], []), "scene_name": scene["name"],
                         "sample_token": sample["token"]},
            })  # fmt: skip
        return out


def _load_tags(path: str) -> dict[str, set[str]]:
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError) as err:
        raise DatasetError(f"tags file {path} is unreadable: {err}") from None
    unknown = sorted(set(data) - set(TAGS))
    if unknown:
        raise DatasetError(
            f"tags file {path}: unknown tag(s) {', '.join(unknown)} (known: {', '.join(TAGS)})"
        )
    return {t: set(names) for t, names in data.items()}


def write_shard(root: Path, name: str, samples: list[dict]) -> list[dict]:
    """The world's three shard files, the meta last: its presence marks the shard complete."""
    np.save(root / f"{name}.images.tmp.npy", np.stack([s["images"] for s in samples]))
    np.savez(root / f"{name}.labels.tmp.npz", **{k: np.stack([s[k] for s in samples]) for k in ARRAY_KEYS})
    os.replace(root / f"{name}.images.tmp.npy", root / f"{name}.images.npy")
    os.replace(root / f"{name}.labels.tmp.npz", root / f"{name}.labels.npz")
    metas = [s["meta"] for s in samples]
    tmp = root / f"{name}.meta.tmp"
    tmp.write_text("".join(json.dumps(m) + "\n" for m in metas))
    os.replace(tmp, root / f"{name}.meta.jsonl")
    return metas


def convert(cfg: ConvertConfig, progress=None, conv: Converter | None = None) -> dict:
    """Convert the split (through ``conv`` where the caller opened the dataroot already); returns
    the index written to OUT/<split>/index.json. ``progress(n)`` is told of each scene done."""
    conv = conv or Converter(cfg)
    root = Path(cfg.out) / cfg.split
    root.mkdir(parents=True, exist_ok=True)
    per = cfg.scenes_per_shard
    shards, metas_all = [], []
    for shard, first in enumerate(range(0, len(conv.scenes), per)):
        name = f"shard-{shard:05d}"
        meta_path = root / f"{name}.meta.jsonl"
        scenes = range(first, min(first + per, len(conv.scenes)))
        if meta_path.exists():  # converted in an earlier run
            metas = [json.loads(line) for line in meta_path.read_text().splitlines()]
            if progress is not None:
                progress(len(scenes))
        else:
            samples = []
            for i in scenes:
                samples += conv.scene_samples(i)
                if progress is not None:
                    progress(1)
            metas = write_shard(root, name, samples)
        shards.append({"name": name, "samples": len(metas)})
        metas_all += metas
    index = {
        "split": cfg.split, "seed": 0, "image_size": list(cfg.image_size), "samples": len(metas_all),
        "shards": shards, "critical": 0,
        "tags": {t: sum(t in m["tags"] for m in metas_all) for t in TAGS},
        "scenarios": {"nuscenes": len(metas_all)}, "critical_share": 0.0,
        "source": {"dataset": "nuscenes", "version": cfg.version, "dataroot": str(cfg.dataroot),
                   "scenes": len(conv.scenes), "drivelm": cfg.drivelm, "tags": cfg.tags},
    }  # fmt: skip
    (root / "index.json").write_text(json.dumps(index, indent=2))
    return index
