"""The world's frames written as a nuScenes dataset, in nuScenes' own on-disk format.

``python -m model.world export-nuscenes --data DIR --split val --scenes N --out NUSC_DIR`` reads
the shards that ``generate`` wrote, simulates each scene again from its seed (the world is
deterministic; a check against the shard's labels says so) and writes what nuscenes-devkit reads:

    NUSC_DIR/<version>/{scene,sample,sample_data,ego_pose,calibrated_sensor,sensor,
                        sample_annotation,instance,category,attribute,visibility,log,map}.json
    NUSC_DIR/samples/CAM_*/<scene>__CAM_*__<timestamp>.jpg
    NUSC_DIR/maps/<token>.png                    (the raster prior table ``map`` points at)
    NUSC_DIR/maps/expansion/<location>.json      (what ``NuScenesMap`` loads)
    NUSC_DIR/can_bus/<scene>_pose.json           (the CAN bus expansion's ego speed, as VAD reads it)

A world scene keeps 10 labelled keyframes, each needing 2 s of history and 3 s of future, so a
nuScenes scene here holds ``HISTORY + FRAMES + FUTURE`` = 20 samples at 2 Hz: sample
``HISTORY + k`` is the shard's frame k (its images are the shard's), the others are rendered
here. Each world scene lies on its own 1 km tile of one map, so scenes never overlap.

What the world does not have is written plainly: no lidar or radar (``num_lidar_pts`` is 1 for
every box, so VAD's validity filter keeps them all), a blank raster map prior, and every agent
annotated at every sample (the world knows them all). Images stay at the shards' size; the
intrinsics in ``calibrated_sensor`` are the rig's at that size.
"""

from __future__ import annotations

import hashlib
import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from model.world.camera import CAMERAS, CameraRig
from model.world.classes import BARRIER, BUS, CAR, CYCLIST, DIVIDER, PED_CROSSING, PEDESTRIAN, TRUCK
from model.world.dataset import make_scene
from model.world.labels import SceneLabeller
from model.world.quaternions import quaternion_matrix, quaternion_yaw
from model.world.reader import WorldReader
from model.world.render import render
from model.world.roads import Road, RoadMap, map_elements
from model.world.scenes import FRAMES, FUTURE, HISTORY, KEY_STEP, Scene
from model.world.shapes import agent_parts, transform_parts
from model.world.style import sample_style
from model.world.traffic import DT

VERSIONS = ("v1.0-mini", "v1.0-trainval")
TILE = 1000.0  # m between scene origins on the shared map; a world layout spans < 450 m
OPEN_END = 60.0  # m a road polygon runs on past an open road end, beyond any perception range
BASE_TIME = 1_533_000_000_000_000  # us, a nuScenes-like epoch; scenes are 1000 s apart
CATEGORY = {
    CAR: "vehicle.car",
    TRUCK: "vehicle.truck",
    BUS: "vehicle.bus.rigid",
    PEDESTRIAN: "human.pedestrian.adult",
    CYCLIST: "vehicle.bicycle",
    BARRIER: "movable_object.barrier",
}
ATTRIBUTE = {CAR: "vehicle.moving", TRUCK: "vehicle.moving", BUS: "vehicle.moving",
             PEDESTRIAN: "pedestrian.moving", CYCLIST: "cycle.with_rider"}  # fmt: skip
# nuScenes' own vocabularies, written whole so the tables look like the real ones
CATEGORIES = (
    "animal", "human.pedestrian.adult", "human.pedestrian.child", "human.pedestrian.construction_worker",
    "human.pedestrian.personal_mobility", "human.pedestrian.police_officer", "human.pedestrian.stroller",
    "human.pedestrian.wheelchair", "movable_object.barrier", "movable_object.debris",
    "movable_object.pushable_pullable", "movable_object.trafficcone", "static_object.bicycle_rack",
    "vehicle.bicycle", "vehicle.bus.bendy", "vehicle.bus.rigid", "vehicle.car", "vehicle.construction",
    "vehicle.emergency.ambulance", "vehicle.emergency.police", "vehicle.motorcycle", "vehicle.trailer",
    "vehicle.truck",
)  # fmt: skip
ATTRIBUTES = ("vehicle.moving", "vehicle.stopped", "vehicle.parked", "cycle.with_rider",
              "cycle.without_rider", "pedestrian.sitting_lying_down", "pedestrian.standing",
              "pedestrian.moving")  # fmt: skip
VISIBILITY = (("1", "v0-40"), ("2", "v40-60"), ("3", "v60-80"), ("4", "v80-100"))
TABLES = ("category", "attribute", "visibility", "instance", "sensor", "calibrated_sensor", "ego_pose",
          "log", "scene", "sample", "sample_data", "sample_annotation", "map")  # fmt: skip
MAP_LAYERS = ("node", "line", "polygon", "drivable_area", "road_segment", "road_block", "lane",
              "ped_crossing", "walkway", "stop_line", "carpark_area", "road_divider", "lane_divider",
              "traffic_light", "lane_connector")  # fmt: skip


def token(*parts: object) -> str:
    """A stable 32-hex nuScenes token for a record named by ``parts``."""
    return hashlib.md5("/".join(map(str, parts)).encode()).hexdigest()


@dataclass(frozen=True)
class ExportConfig:
    data: str  # dataset folder written by ``python -m model.world generate``
    splits: tuple[str, ...]  # of "train", "val"
    scenes: int  # the first N complete scenes of each split
    out: str
    version: str = "v1.0-trainval"
    location: str = "boston-seaport"  # NuScenesMap accepts only nuScenes' four map names
    quality: int = 95  # JPEG


def scene_names(version: str, split: str) -> list[str]:
    """The devkit's official scene names of the split, so its split lists select these scenes."""
    from nuscenes.utils.splits import create_splits_scenes

    return create_splits_scenes(verbose=False)[f"mini_{split}" if version == "v1.0-mini" else split]


class MapWriter:
    """The map expansion JSON: nodes, lines and polygons and the layers that point at them."""

    def __init__(self):
        self.layers: dict[str, list[dict]] = {name: [] for name in MAP_LAYERS}
        self.bounds = np.array([np.inf, np.inf, -np.inf, -np.inf])

    def _nodes(self, points: np.ndarray, name: str) -> list[str]:
        tokens = []
        for i, (x, y) in enumerate(points):
            tokens.append(token(name, "node", i))
            self.layers["node"].append({"token": tokens[-1], "x": float(x), "y": float(y)})
        self.bounds = np.concatenate([np.minimum(self.bounds[:2], points.min(0)),
                                      np.maximum(self.bounds[2:], points.max(0))])  # fmt: skip
        return tokens

    def polygon(self, points: np.ndarray, name: str) -> str:
        """An outer ring [K, 2] (not repeating its first point) -> its polygon token."""
        tok = token(name, "polygon")
        self.layers["polygon"].append(
            {"token": tok, "exterior_node_tokens": self._nodes(points, name), "holes": []}
        )
        return tok

    def divider(self, points: np.ndarray, name: str) -> None:
        line = token(name, "line")
        self.layers["line"].append({"token": line, "node_tokens": self._nodes(points, name)})
        self.layers["lane_divider"].append(
            {"token": token(name), "line_token": line, "lane_divider_segments": []}
        )

    def road(self, points: np.ndarray, name: str) -> None:
        poly = self.polygon(points, name)
        area = token(name, "drivable_area")
        self.layers["drivable_area"].append({"token": area, "polygon_tokens": [poly]})
        segment = {"token": token(name), "polygon_token": poly, "is_intersection": False}
        self.layers["road_segment"].append({**segment, "drivable_area_token": area})

    def crossing(self, ring: np.ndarray, name: str) -> None:
        poly = self.polygon(ring, name)
        self.layers["ped_crossing"].append(
            {"token": token(name), "polygon_token": poly, "road_segment_token": None}
        )

    def json(self) -> dict:
        edge = [float(self.bounds[2]) + TILE / 2, float(self.bounds[3]) + TILE / 2]
        return {
            "version": "1.3",
            "canvas_edge": edge,
            **self.layers,
            "arcline_path_3": {},
            "connectivity": {},
        }


def road_outline(road: Road, others: list[Road]) -> np.ndarray:
    """A road's surface as one ring [K, 2]: left edge forward, right edge back, at the kerb labels'
    1 m spacing. An open end that stops in the open (not inside another road) runs on for
    ``OPEN_END`` m, so the union of the roads' polygons (the boundary rule of VAD and MapTR) draws
    no kerb across a road where the world has none."""
    s = np.arange(0.0, road.length + 1e-9, 1.0)
    if road.length - s[-1] > 1e-6:
        s = np.append(s, road.length)
    t_mid = (road.t_left + road.t_right) / 2
    free = {}
    for end, closed in ((0.0, road.closed_start), (road.length, road.closed_end)):
        centre = road.world(np.array([end]), np.array([t_mid]))
        free[end] = not closed and not any(bool(o.on_road(*o.local(centre))[0]) for o in others)
    edges = []
    for t_edge in (road.t_left, road.t_right):
        pts = road.world(s, np.full(len(s), t_edge))
        if free[0.0]:
            pts = np.vstack([pts[:1] - OPEN_END * _direction(road, 0.0), pts])
        if free[road.length]:
            pts = np.vstack([pts, pts[-1:] + OPEN_END * _direction(road, road.length)])
        edges.append(pts)
    return np.vstack([edges[0], edges[1][::-1]])


def _direction(road: Road, s: float) -> np.ndarray:
    h = float(np.asarray(road.heading(np.array([s])))[0])
    return np.array([[np.cos(h), np.sin(h)]])


def write_map(writer: MapWriter, road_map: RoadMap, offset: np.ndarray, scene_name: str) -> None:
    """The world's dividers and crossings as they are; its kerbs as road polygons (see road_outline)."""
    for i, el in enumerate(map_elements(road_map)):
        name = f"{scene_name}/element{i}"
        if el.cls == DIVIDER:
            writer.divider(el.points + offset, name)
        elif el.cls == PED_CROSSING:
            writer.crossing(el.points[:-1] + offset, name)  # the world's ring repeats its first corner
    for i, road in enumerate(road_map.roads):
        others = [r for j, r in enumerate(road_map.roads) if j != i]
        writer.road(road_outline(road, others) + offset, f"{scene_name}/road{i}")


class SceneWriter:
    """Appends one world scene's records to the tables and writes its camera JPEGs."""

    def __init__(self, tables: dict[str, list[dict]], cfg: ExportConfig, rig: CameraRig, log_token: str):
        self.tables, self.cfg, self.rig, self.log_token = tables, cfg, rig, log_token
        self.root = Path(cfg.out)

    def write(self, scene: Scene, name: str, index: int, split: str, world_scene: int, shard_images) -> None:
        """Scene ``world_scene`` of ``split`` as the export's scene ``index``, called ``name``;
        shard_images: uint8 [FRAMES, 6, H, W, 3], the shard's images of its keyframes."""
        t, offset = self.tables, np.array([TILE * index + TILE / 2, TILE / 2])
        first = int(scene.frame_steps[0]) - HISTORY * KEY_STEP
        steps = first + KEY_STEP * np.arange(HISTORY + FRAMES + FUTURE)
        sample_tokens = [token(name, "sample", k) for k in range(len(steps))]
        calib = self._calibration(name)
        renderer = _ContextRenderer(self.rig, scene)
        times = [BASE_TIME + index * 1_000_000_000 + round(int(st) * DT * 1e6) for st in steps]
        for k, step in enumerate(steps):
            x, y, yaw = (float(v) for v in scene.log.ego[step])
            t["sample"].append({"token": sample_tokens[k], "timestamp": times[k], "scene_token": token(name),
                                "prev": sample_tokens[k - 1] if k else "",
                                "next": sample_tokens[k + 1] if k + 1 < len(steps) else ""})  # fmt: skip
            frame = k - HISTORY
            images = shard_images[frame] if 0 <= frame < FRAMES else renderer.images(int(step))
            for c, cam in enumerate(CAMERAS):
                sd = token(name, cam, k)
                t["ego_pose"].append({"token": sd, "timestamp": times[k], "rotation": quaternion_yaw(yaw),
                                      "translation": [x + offset[0], y + offset[1], 0.0]})  # fmt: skip
                filename = f"samples/{cam}/{name}__{cam}__{times[k]}.jpg"
                self._jpeg(images[c], filename)
                t["sample_data"].append({
                    "token": sd, "sample_token": sample_tokens[k], "ego_pose_token": sd,
                    "calibrated_sensor_token": calib[cam], "timestamp": times[k], "fileformat": "jpg",
                    "is_key_frame": True, "height": int(images.shape[1]), "width": int(images.shape[2]),
                    "filename": filename, "prev": token(name, cam, k - 1) if k else "",
                    "next": token(name, cam, k + 1) if k + 1 < len(steps) else "",
                })  # fmt: skip
        self._annotations(scene, name, steps, sample_tokens, offset)
        self._can_bus(scene, name, index, offset)
        t["scene"].append({
            "token": token(name), "log_token": self.log_token, "nbr_samples": len(steps),
            "first_sample_token": sample_tokens[0], "last_sample_token": sample_tokens[-1], "name": name,
            "description": f"world {split} scene {world_scene} ({scene.setup.scenario}); samples "
            f"{HISTORY}..{HISTORY + FRAMES - 1} are its keyframes 0..{FRAMES - 1}",
        })  # fmt: skip

    def _can_bus(self, scene: Scene, name: str, index: int, offset: np.ndarray) -> None:
        """The CAN bus ``pose`` messages, one a simulation step, holding the world's own ego status
        (signed speed, its 0.2 s acceleration, the yaw rate over the neighbouring steps)."""
        log, last = scene.log, len(scene.log.ego) - 1
        rows = []
        for st in range(2, last):
            x, y, yaw = (float(v) for v in log.ego[st])
            accel = (log.ego_v[st] - log.ego_v[st - 2]) / (2 * DT)
            yaw_rate = float(np.angle(np.exp(1j * (log.ego[st + 1, 2] - log.ego[st - 1, 2])))) / (2 * DT)
            rows.append({"utime": BASE_TIME + index * 1_000_000_000 + round(st * DT * 1e6),
                         "pos": [x + offset[0], y + offset[1], 0.0], "orientation": quaternion_yaw(yaw),
                         "vel": [float(log.ego_v[st]), 0.0, 0.0], "accel": [float(accel), 0.0, 0.0],
                         "rotation_rate": [0.0, 0.0, yaw_rate]})  # fmt: skip
        (self.root / "can_bus" / f"{name}_pose.json").write_text(json.dumps(rows))

    def _calibration(self, name: str) -> dict[str, str]:
        out = {}
        for cam in self.rig.cameras:
            out[cam.name] = token(name, "calibrated_sensor", cam.name)
            rot = cam.ego2cam[:3, :3]  # rows: camera axes in the ego frame
            self.tables["calibrated_sensor"].append({
                "token": out[cam.name], "sensor_token": token("sensor", cam.name),
                "translation": [float(v) for v in cam.position], "rotation": quaternion_matrix(rot.T),
                "camera_intrinsic": [[float(v) for v in row] for row in cam.intrinsics],
            })  # fmt: skip
        return out

    def _jpeg(self, image: np.ndarray, filename: str) -> None:
        buf = io.BytesIO()
        Image.fromarray(image).save(buf, format="JPEG", quality=self.cfg.quality)
        (self.root / filename).write_bytes(buf.getvalue())

    def _annotations(self, scene: Scene, name: str, steps: np.ndarray, samples: list[str], offset) -> None:
        t, log = self.tables, scene.log
        for n, agent in enumerate(scene.agents):
            inst = token(name, "instance", n)
            anns = [token(name, "ann", n, k) for k in range(len(steps))]
            length, width, height = agent.size
            attr = [token("attribute", ATTRIBUTE[agent.cls])] if agent.cls in ATTRIBUTE else []
            for k, step in enumerate(steps):
                x, y, yaw = (float(v) for v in log.agents[step, n])
                t["sample_annotation"].append({
                    "token": anns[k], "sample_token": samples[k], "instance_token": inst,
                    "visibility_token": "4", "attribute_tokens": attr,
                    "translation": [x + offset[0], y + offset[1], height / 2],
                    "size": [width, length, height],
                    "rotation": quaternion_yaw(yaw), "prev": anns[k - 1] if k else "",
                    "next": anns[k + 1] if k + 1 < len(steps) else "", "num_lidar_pts": 1, "num_radar_pts": 0,
                })  # fmt: skip
            t["instance"].append({"token": inst, "category_token": token("category", CATEGORY[agent.cls]),
                                  "nbr_annotations": len(anns), "first_annotation_token": anns[0],
                                  "last_annotation_token": anns[-1]})  # fmt: skip


class _ContextRenderer:
    """Images of the history and future samples that the shards do not hold (SceneRenderer's loop
    at any simulation step; their noise differs from the shard's, their content does not)."""

    def __init__(self, rig: CameraRig, scene: Scene):
        self.rig, self.scene = rig, scene
        self.rng = np.random.default_rng([scene.seed, 7])
        self.style = sample_style(np.random.default_rng([scene.seed, 1]))
        self.parts = [agent_parts(a.cls, *a.size, np.random.default_rng(a.parts_seed)) for a in scene.agents]

    def images(self, step: int) -> np.ndarray:
        log, pose = self.scene.log, tuple(float(v) for v in self.scene.log.ego[step])
        c, s = np.cos(pose[2]), np.sin(pose[2])
        visible = []
        for n, p in enumerate(self.parts):
            dx, dy = log.agents[step, n, 0] - pose[0], log.agents[step, n, 1] - pose[1]
            yaw = float(np.angle(np.exp(1j * (log.agents[step, n, 2] - pose[2]))))
            visible.append(transform_parts(p, float(dx * c + dy * s), float(-dx * s + dy * c), yaw))
        parts = np.concatenate(visible) if visible else np.zeros((0, 10))
        return render(self.rig, self.scene.setup.layout.road_map, pose, parts, self.style, self.rng)


def _static_tables(tables: dict[str, list[dict]]) -> None:
    tables["category"] += [{"token": token("category", n), "name": n, "description": n} for n in CATEGORIES]
    tables["attribute"] += [{"token": token("attribute", n), "name": n, "description": n} for n in ATTRIBUTES]
    tables["visibility"] += [{"token": tok, "level": lvl, "description": lvl} for tok, lvl in VISIBILITY]
    tables["sensor"] += [{"token": token("sensor", c), "channel": c, "modality": "camera"} for c in CAMERAS]


def _complete_scenes(reader: WorldReader) -> dict[int, list[int]]:
    """{world scene: its sample indices} for the scenes whose FRAMES keyframes are all in the shards."""
    frames: dict[int, list[int]] = {}
    for i, m in enumerate(reader.meta):
        frames.setdefault(int(m["scene"]), []).append(i)
    return {s: idx for s, idx in frames.items() if len(idx) == FRAMES}


def export(cfg: ExportConfig, progress=None) -> dict:
    """Write the first ``cfg.scenes`` world scenes of each split in ``cfg.splits`` as one nuScenes
    dataroot (both splits in the same tables, as nuScenes ships them); ``progress(n)`` hears of
    each scene. Returns {scenes, samples, images}."""
    if cfg.version not in VERSIONS:
        raise ValueError(f"--version must be one of {', '.join(VERSIONS)}, got {cfg.version!r}")
    readers = {split: WorldReader(cfg.data, split) for split in cfg.splits}
    plans = {}
    for split, reader in readers.items():
        complete, names = _complete_scenes(reader), scene_names(cfg.version, split)
        if cfg.scenes > min(len(complete), len(names)):
            raise ValueError(f"--scenes {cfg.scenes}: the {split} shards hold {len(complete)} complete "
                             f"scenes and {cfg.version} names {len(names)} {split} scenes")  # fmt: skip
        plans[split] = (list(complete.items())[: cfg.scenes], names)
    root = Path(cfg.out)
    for cam in CAMERAS:
        (root / "samples" / cam).mkdir(parents=True, exist_ok=True)
    for folder in ("maps/expansion", "can_bus", cfg.version):
        (root / folder).mkdir(parents=True, exist_ok=True)
    tables: dict[str, list[dict]] = {name: [] for name in TABLES}
    _static_tables(tables)
    map_tok = token("map", cfg.location)
    # the devkit opens this raster prior's path at load; the world has none to give, so it is blank
    Image.new("L", (8, 8)).save(root / "maps" / f"{map_tok}.png")
    map_writer, index = MapWriter(), 0
    for split, (scenes, names) in plans.items():
        reader, log_tok = readers[split], token("log", split)
        tables["log"].append({"token": log_tok, "logfile": f"world-{split}", "vehicle": "world",
                              "date_captured": "2026-01-01", "location": cfg.location})  # fmt: skip
        writer = SceneWriter(tables, cfg, CameraRig.build(*reader.image_size), log_tok)
        for n, (world_scene, idx) in enumerate(scenes):
            scene = make_scene(split, world_scene, int(reader.index["seed"]))
            _check_same(scene, reader.meta[idx[0]], reader.labels(idx[0]))
            images = np.stack([reader[i]["images"] for i in idx])
            writer.write(scene, names[n], index, split, world_scene, images)
            offset = np.array([TILE * index + TILE / 2, TILE / 2])
            write_map(map_writer, scene.setup.layout.road_map, offset, names[n])
            index += 1
            if progress is not None:
                progress(1)
    tables["map"].append({"token": map_tok, "log_tokens": [r["token"] for r in tables["log"]],
                          "category": "semantic_prior", "filename": f"maps/{map_tok}.png"})  # fmt: skip
    for name, rows in tables.items():
        (root / cfg.version / f"{name}.json").write_text(json.dumps(rows))
    (root / "maps" / "expansion" / f"{cfg.location}.json").write_text(json.dumps(map_writer.json()))
    return {"scenes": index, "samples": len(tables["sample"]), "images": len(tables["sample_data"])}


def _check_same(scene: Scene, meta: dict, labels: dict) -> None:
    """The scene simulated here must be the one the shard holds (same code, same seed)."""
    again = SceneLabeller(scene).ego(int(scene.frame_steps[0]))["ego_future"]
    if scene.seed != meta["scene_seed"] or not np.allclose(again, labels["ego_future"], atol=1e-4):
        raise RuntimeError(f"scene {meta['scene']}: simulating it again does not give the shard's "
                           "labels; the world's code changed since the shards were written: "
                           "generate them again")  # fmt: skip
