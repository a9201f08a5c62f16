"""How far a converted world export is from the world itself: the round trip's figures.

``python -m model.nuscenes roundtrip --world W --dataroot D --converted C`` after
``python -m model.world export-nuscenes --data W --out D`` and ``convert --dataroot D --out C``
pairs each world keyframe with its converted sample (export sample HISTORY + k is world frame k)
and reports the largest differences, against issue 18's bars. Boundaries are compared with the
other side's geometry, not piece for piece: VAD's boundary (the outline of the union of road
polygons) is cut into pieces elsewhere than the world's kerbs, which meet at each corner that the
outline turns, so each side's points are measured against the other's lines, both ways.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from model.nuscenes.convert import reference_frame
from model.nuscenes.devkit import load, load_map
from model.nuscenes.ego import vad_command
from model.nuscenes.map import MapLabeller
from model.world.classes import BOUNDARY, DIVIDER, PED_CROSSING
from model.world.dataset import make_scene
from model.world.geometry import to_frame
from model.world.reader import WorldReader
from model.world.roads import map_elements
from model.world.scenes import HISTORY

BARS = {"ego_future": 1e-3, "agent_boxes": 1e-2, "map_points": 5e-2}


def segment_distance(points: np.ndarray, lines: list[np.ndarray]) -> np.ndarray:
    """Distance [N] from each point [N, 2] to the nearest of the polylines [K, 2]."""
    best = np.full(len(points), np.inf)
    for line in lines:
        a, ab = line[:-1], np.diff(line, axis=0)
        t = np.clip(((points[:, None] - a) * ab).sum(-1) / np.maximum((ab**2).sum(1), 1e-12), 0, 1)
        best = np.minimum(best, np.linalg.norm(points[:, None] - (a + t[..., None] * ab), axis=-1).min(1))
    return best


@dataclass
class RoundTrip:
    """Largest differences over the paired samples (m, or m/s for velocities)."""

    samples: int = 0
    ego_future: float = 0.0
    ego_status: float = 0.0
    agent_boxes: float = 0.0
    agent_velocity: float = 0.0
    map_points: float = 0.0  # dividers and crossings, piece for piece
    boundary_on_outline: float = 0.0  # world boundary points to the converter's outline
    boundary_on_kerbs: float = 0.0  # converted boundary points to the world's kerbs
    boundary_off_share: float = 0.0  # share of converted boundary points > 5e-2 m off the kerbs
    mismatches: list[str] = field(default_factory=list)  # counts, classes or commands that differ

    def passes(self) -> bool:
        within = (
            self.ego_future < BARS["ego_future"],
            self.agent_boxes < BARS["agent_boxes"],
            self.map_points < BARS["map_points"],
            self.boundary_on_outline < BARS["map_points"],
            self.boundary_on_kerbs < BARS["map_points"],
        )
        return not self.mismatches and all(within)


def measure(world: str | Path, dataroot: str | Path, converted: str | Path, split: str = "val") -> RoundTrip:
    w, c = WorldReader(world, split), WorldReader(converted, split)
    version = c.index.get("source", {}).get("version", "v1.0-trainval")
    nusc = load(dataroot, version)
    outlines: dict[str, MapLabeller] = {}
    scenes = sorted({m["scene"] for m in w.meta})
    at = {(m["scene"], m["frame"]): j for j, m in enumerate(c.meta)}
    out, off, seen, cache = RoundTrip(), 0, 0, {}
    for i, m in enumerate(w.meta):
        j = at.get((scenes.index(m["scene"]), m["frame"] + HISTORY))
        if j is None:
            continue  # the export took fewer scenes than the world holds
        a, b, cm = w.labels(i), c.labels(j), c.meta[j]
        out.samples += 1
        where = f"world scene {m['scene']} frame {m['frame']}"
        out.ego_future = max(out.ego_future, float(np.abs(a["ego_future"] - b["ego_future"]).max()))
        out.ego_status = max(out.ego_status, float(np.abs(a["ego_status"] - b["ego_status"]).max()))
        if b["command"] != vad_command(a["ego_future"], a["ego_future_mask"]):
            out.mismatches.append(f"{where}: command")
        ma, mb = a["agent_mask"], b["agent_mask"]
        if ma.sum() != mb.sum() or (a["agent_cls"][ma] != b["agent_cls"][mb]).any():
            out.mismatches.append(f"{where}: agents")
            continue
        if ma.any():
            out.agent_boxes = max(
                out.agent_boxes, float(np.abs(a["agent_boxes"][ma] - b["agent_boxes"][mb]).max())
            )
            out.agent_velocity = max(
                out.agent_velocity, float(np.abs(a["agent_vel"][ma] - b["agent_vel"][mb]).max())
            )
        for cls in (DIVIDER, PED_CROSSING):
            pa = a["map_points"][a["map_mask"] & (a["map_cls"] == cls)]
            pb = b["map_points"][b["map_mask"] & (b["map_cls"] == cls)]
            if len(pa) != len(pb):
                out.mismatches.append(f"{where}: map class {cls} pieces {len(pa)} vs {len(pb)}")
                continue
            for piece in pa:
                out.map_points = max(out.map_points, float(np.abs(pb - piece).max(axis=(1, 2)).min()))
        # boundaries, against the other side's geometry
        if m["scene"] not in cache:
            scene = make_scene(split, m["scene"], int(w.index["seed"]))
            cache[m["scene"]] = (
                scene,
                [e.points for e in map_elements(scene.setup.layout.road_map) if e.cls == BOUNDARY],
            )
        scene, kerbs = cache[m["scene"]]
        pose = tuple(float(v) for v in scene.log.ego[int(scene.frame_steps[m["frame"]])])
        world_kerbs = [to_frame(k, pose) for k in kerbs]
        sample = nusc.get("sample", cm["sample_token"])
        location = cm["layout"]
        if location not in outlines:
            outlines[location] = MapLabeller(load_map(dataroot, location))
        ref = reference_frame(nusc, sample)
        outline = [ref.points_2d(p) for cls, p in outlines[location].polylines(ref) if cls == BOUNDARY]
        pa = a["map_points"][a["map_mask"] & (a["map_cls"] == BOUNDARY)].reshape(-1, 2)
        pb = b["map_points"][b["map_mask"] & (b["map_cls"] == BOUNDARY)].reshape(-1, 2)
        if len(pa) and outline:
            out.boundary_on_outline = max(out.boundary_on_outline, float(segment_distance(pa, outline).max()))
        if len(pb) and world_kerbs:
            d = segment_distance(pb, world_kerbs)
            out.boundary_on_kerbs = max(out.boundary_on_kerbs, float(d.max()))
            off, seen = off + int((d >= BARS["map_points"]).sum()), seen + len(pb)
    out.boundary_off_share = off / max(seen, 1)
    return out


def report(rt: RoundTrip) -> str:
    rows = [
        f"{k}: {v:.3g}" if isinstance(v, float) else f"{k}: {v}"
        for k, v in asdict(rt).items()
        if k != "mismatches"
    ]
    rows.append(f"mismatches: {len(rt.mismatches)}" + "".join(f"\n  {x}" for x in rt.mismatches[:10]))
    rows.append("bars (ego future 1e-3 m, boxes 1e-2 m, map 5e-2 m, classes and commands equal): "
                + ("met" if rt.passes() else "MISSED"))  # fmt: skip
    return "\n".join(rows)
