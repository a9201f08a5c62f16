"""Map labels of a nuScenes sample through the devkit's map API: divider, ped_crossing, boundary.

The classes as VAD and MapTR build them from the map expansion: dividers are the ``road_divider``
and ``lane_divider`` lines, crossings the outlines of the ``ped_crossing`` polygons, and the
boundary is the outline (outer rings and holes) of the union of ``road_segment`` and ``lane``
polygons. Each is taken into the sample's ego frame and clipped to the perception range exactly
as the world clips its own (``model.world.labels``): densified at 0.25 m, cut into runs inside
the range at least 1 m long, each resampled to 20 points, nearest first, at most MAX_MAP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import MultiPolygon, Polygon

from model.nuscenes.frames import EgoFrame
from model.world.classes import BOUNDARY, DIVIDER, PED_CROSSING
from model.world.labels import MAP_POINTS, MAX_MAP, RANGE_X, RANGE_Y, densify, in_range, resample

DIVIDER_LAYERS = ("road_divider", "lane_divider")
BOUNDARY_LAYERS = ("road_segment", "lane")
REACH = float(np.hypot(RANGE_X, RANGE_Y)) + 1.0  # m, a geometry farther than this from the ego is out


def clip_to_range(points: np.ndarray) -> list[np.ndarray]:
    """An ego-frame polyline [K, 2] -> its pieces inside the perception range, each [MAP_POINTS, 2]."""
    if len(points) < 2 or (not in_range(points).any() and not (np.abs(points).max(0) < 80).all()):
        return []
    pts = densify(points)
    inside = in_range(pts)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], inside.astype(np.int8), [0]])))
    return [resample(pts[a:b]) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a >= 4]


def start_outside(ring: np.ndarray) -> np.ndarray:
    """A closed ring [K, 2] (last point = first) re-started at a vertex outside the range, so that
    a stretch of kerb crossing the ring's seam comes out as one piece, not two."""
    outside = np.flatnonzero(~in_range(ring[:-1]))
    if not len(outside):
        return ring
    i = int(outside[0])
    return np.vstack([ring[i:-1], ring[: i + 1]])


@dataclass(frozen=True)
class _Geometry:
    cls: int
    coords: np.ndarray | None  # [K, 2] global, for lines and crossing outlines
    polygon: Polygon | None  # for the boundary's union
    bounds: tuple[float, float, float, float]


class MapLabeller:
    """Reads one location's map expansion once; ``labels(ref)`` gives a sample's map arrays."""

    def __init__(self, nusc_map):
        geoms: list[_Geometry] = []
        for layer in DIVIDER_LAYERS:
            for rec in getattr(nusc_map, layer):
                line = nusc_map.extract_line(rec["line_token"])
                if not line.is_empty:
                    geoms.append(_Geometry(DIVIDER, np.asarray(line.coords)[:, :2], None, line.bounds))
        for rec in nusc_map.ped_crossing:
            poly = nusc_map.extract_polygon(rec["polygon_token"])
            geoms.append(_Geometry(PED_CROSSING, np.asarray(poly.exterior.coords)[:, :2], None, poly.bounds))
        for layer in BOUNDARY_LAYERS:
            for rec in getattr(nusc_map, layer):
                poly = nusc_map.extract_polygon(rec["polygon_token"])
                poly = poly if poly.is_valid else poly.buffer(0)  # a few real polygons touch themselves
                if not poly.is_empty:
                    geoms.append(_Geometry(BOUNDARY, None, poly, poly.bounds))
        self.geoms = geoms
        self.bounds = np.array([g.bounds for g in geoms]).reshape(-1, 4)  # [G, 4] xmin ymin xmax ymax

    def near(self, xy: np.ndarray) -> list[_Geometry]:
        b = self.bounds
        hit = (b[:, 0] <= xy[0] + REACH) & (b[:, 2] >= xy[0] - REACH)
        hit &= (b[:, 1] <= xy[1] + REACH) & (b[:, 3] >= xy[1] - REACH)
        return [self.geoms[i] for i in np.flatnonzero(hit)]

    def polylines(self, ref: EgoFrame) -> list[tuple[int, np.ndarray]]:
        """(class, global polyline [K, 2]) of every map element near the ego of ``ref``."""
        near = self.near(ref.xy)
        out = [(g.cls, g.coords) for g in near if g.coords is not None]
        polys = [g.polygon for g in near if g.polygon is not None]
        if polys:
            union = shapely.unary_union(polys)
            parts = union.geoms if isinstance(union, MultiPolygon) else [union]
            for part in parts:
                if isinstance(part, Polygon):
                    for ring in (part.exterior, *part.interiors):
                        out.append((BOUNDARY, np.asarray(ring.coords)[:, :2]))
        return out

    def labels(self, ref: EgoFrame) -> dict[str, np.ndarray]:
        """map_points [MAX_MAP, MAP_POINTS, 2], map_cls [MAX_MAP], map_mask [MAX_MAP]."""
        pieces = []
        for cls, coords in self.polylines(ref):
            pts = ref.points_2d(coords)
            if cls == BOUNDARY:
                pts = start_outside(pts)
            for piece in clip_to_range(pts):
                pieces.append((float(np.hypot(*piece.T).min()), cls, piece))
        pieces.sort(key=lambda p: p[0])
        out = {
            "map_points": np.zeros((MAX_MAP, MAP_POINTS, 2), np.float32),
            "map_cls": np.zeros(MAX_MAP, np.int64),
            "map_mask": np.zeros(MAX_MAP, bool),
        }
        for row, (_, cls, pts) in enumerate(pieces[:MAX_MAP]):
            out["map_points"][row], out["map_cls"][row], out["map_mask"][row] = pts, cls, True
        return out
