"""Road geometry: straight and arc roads, their lanes, markings, crossings and curbs.

A road is a reference line with a curvilinear frame (s along it, t to its left). Right-hand
traffic: the ``lanes_fwd`` lanes drive along +s on the right (t < 0), the ``lanes_bwd`` lanes
drive along -s on the left. Every question the world asks of the ground (is this point on the
road, which paint is here, where is the curb) is answered in that frame, analytically, so the
renderer stays crisp at any resolution and the labels agree with the pixels by construction.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from model.world.classes import BOUNDARY, DIVIDER, PED_CROSSING

# Ground materials, as painted by RoadMap.paint and coloured by the renderer.
OFFROAD, SIDEWALK, CURB, ASPHALT, WHITE_PAINT, YELLOW_PAINT = range(6)

LINE_WIDTH = 0.15  # m, painted lines
DASH, GAP = 3.0, 6.0  # m, dashed lane lines
CURB_WIDTH = 0.3  # m, the kerb stone outside the boundary
SIDEWALK_WIDTH = 2.5  # m, beyond the kerb
CROSSING_WIDTH = 4.0  # m along the road
STRIPE = 0.6  # m, zebra stripe and gap across the road


def wrap_angle(a: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass(frozen=True)
class Road(ABC):
    """Cross-section and markings shared by straight and arc roads; s runs over [0, length]."""

    length: float
    lanes_fwd: int
    lanes_bwd: int
    lane_width: float
    shoulder: float
    center_dashed: bool = False  # dashed centre line: overtaking allowed
    closed_start: bool = False  # a kerb across s = 0 (dead end)
    closed_end: bool = False  # a kerb across s = length
    crossings: tuple[float, ...] = ()  # s of each zebra crossing's centre
    quiet: tuple[tuple[float, float], ...] = ()  # s intervals without markings (junction interiors)

    # -- the cross-section ------------------------------------------------------------------
    @property
    def t_right(self) -> float:
        return -(self.lanes_fwd * self.lane_width + self.shoulder)

    @property
    def t_left(self) -> float:
        return self.lanes_bwd * self.lane_width + self.shoulder

    def lane_center_t(self, lane: int, forward: bool) -> float:
        """t of the centre of lane ``lane`` (0 = next to the centre line) in the given direction."""
        off = (lane + 0.5) * self.lane_width
        return -off if forward else off

    def line_offsets(self) -> list[tuple[float, bool, bool]]:
        """Painted lines as (t, dashed, yellow): the centre line and the lane separators."""
        lines = [(0.0, self.center_dashed, True)] if self.lanes_fwd and self.lanes_bwd else []
        lines += [(-k * self.lane_width, True, False) for k in range(1, self.lanes_fwd)]
        lines += [(k * self.lane_width, True, False) for k in range(1, self.lanes_bwd)]
        return lines

    # -- frames, provided by the subclasses ---------------------------------------------------
    @abstractmethod
    def local(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points [..., 2] -> (s, t), each [...]."""

    @abstractmethod
    def world(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        """(s, t) -> world points [..., 2]."""

    @abstractmethod
    def heading(self, s: np.ndarray) -> np.ndarray:
        """Yaw of the reference line at s (radians, world frame)."""

    # -- point queries ------------------------------------------------------------------------
    def on_road(self, s: np.ndarray, t: np.ndarray, margin: float = 0.0) -> np.ndarray:
        return (
            (s >= -margin)
            & (s <= self.length + margin)
            & (t >= self.t_right - margin)
            & (t <= self.t_left + margin)
        )

    def in_quiet(self, s: np.ndarray) -> np.ndarray:
        mask = np.zeros(np.shape(s), dtype=bool)
        for a, b in self.quiet:
            mask |= (s >= a) & (s <= b)
        return mask

    def paint(self, s: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Material of points already known to lie on this road: asphalt, lines, zebras."""
        mat = np.full(np.shape(s), ASPHALT, dtype=np.uint8)
        marked = ~self.in_quiet(s)
        for t0, dashed, yellow in self.line_offsets():
            on = np.abs(t - t0) < LINE_WIDTH / 2
            if dashed:
                on &= np.mod(s, DASH + GAP) < DASH
            mat[on & marked] = YELLOW_PAINT if yellow else WHITE_PAINT
        lanes = (t > -self.lanes_fwd * self.lane_width) & (t < self.lanes_bwd * self.lane_width)
        for sc in self.crossings:
            zebra = (np.abs(s - sc) < CROSSING_WIDTH / 2) & lanes
            zebra &= np.mod(t - self.t_right, 2 * STRIPE) < STRIPE
            mat[zebra] = WHITE_PAINT
        return mat


@dataclass(frozen=True)
class StraightRoad(Road):
    origin: tuple[float, float] = (0.0, 0.0)
    yaw: float = 0.0

    def local(self, xy):
        c, si = np.cos(self.yaw), np.sin(self.yaw)
        d = xy - np.asarray(self.origin)
        return d[..., 0] * c + d[..., 1] * si, -d[..., 0] * si + d[..., 1] * c

    def world(self, s, t):
        c, si = np.cos(self.yaw), np.sin(self.yaw)
        s, t = np.asarray(s, float), np.asarray(t, float)
        return np.stack([self.origin[0] + s * c - t * si, self.origin[1] + s * si + t * c], axis=-1)

    def heading(self, s):
        return np.full(np.shape(s), self.yaw)


@dataclass(frozen=True)
class ArcRoad(Road):
    """A circular reference line: ``turn`` +1 bends left (counter-clockwise), -1 right."""

    center: tuple[float, float] = (0.0, 0.0)
    radius: float = 100.0
    start_angle: float = 0.0  # polar angle of s = 0 around the centre
    turn: int = 1

    def local(self, xy):
        d = xy - np.asarray(self.center)
        phi = np.arctan2(d[..., 1], d[..., 0])
        mid = self.start_angle + self.turn * self.length / (2 * self.radius)
        s = self.length / 2 + self.turn * wrap_angle(phi - mid) * self.radius
        dist = np.hypot(d[..., 0], d[..., 1])
        t = (self.radius - dist) if self.turn > 0 else (dist - self.radius)
        return s, t

    def world(self, s, t):
        s, t = np.asarray(s, float), np.asarray(t, float)
        ang = self.start_angle + self.turn * s / self.radius
        r = self.radius - self.turn * t
        return np.stack([self.center[0] + r * np.cos(ang), self.center[1] + r * np.sin(ang)], axis=-1)

    def heading(self, s):
        return wrap_angle(
            self.start_angle + self.turn * np.asarray(s, float) / self.radius + self.turn * np.pi / 2
        )


@dataclass(frozen=True)
class Polyline:
    """A map element: class index into MAP_CLASSES and its points [N, 2] (world frame here)."""

    cls: int
    points: np.ndarray


@dataclass(frozen=True)
class RoadMap:
    roads: tuple[Road, ...]
    kind: str = "straight"  # the layout's name, for tags and QA only

    # -- point queries ------------------------------------------------------------------------
    def drivable(self, xy: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """True where a point [..., 2] is on some road (``margin`` < 0 shrinks the roads)."""
        out = np.zeros(xy.shape[:-1], dtype=bool)
        for road in self.roads:
            s, t = road.local(xy)
            out |= road.on_road(s, t, margin)
        return out

    def paint(self, xy: np.ndarray) -> np.ndarray:
        """Ground material at world points [..., 2] (OFFROAD ... YELLOW_PAINT)."""
        mat = np.full(xy.shape[:-1], OFFROAD, dtype=np.uint8)
        near = np.full(xy.shape[:-1], np.inf)  # distance outside the nearest road edge
        on_any = np.zeros(xy.shape[:-1], dtype=bool)
        locals_ = [road.local(xy) for road in self.roads]
        for road, (s, t) in zip(self.roads, locals_, strict=True):
            inside_s = (s >= 0) & (s <= road.length)
            out_t = np.maximum(road.t_right - t, t - road.t_left)
            out_s = np.maximum(-s, s - road.length)
            d = np.where(inside_s, out_t, np.where(out_t <= 0, out_s, np.inf))
            if not (road.closed_start or road.closed_end):
                d = np.where(inside_s, d, np.inf)
            near = np.minimum(near, np.where(d > 0, d, np.inf))
            on_any |= road.on_road(s, t)
        mat[near < CURB_WIDTH + SIDEWALK_WIDTH] = SIDEWALK
        mat[near < CURB_WIDTH] = CURB
        # Paint road by road; where roads overlap (junctions) the quiet intervals keep it bare.
        for road, (s, t) in zip(self.roads, locals_, strict=True):
            on = road.on_road(s, t)
            if on.any():
                mat[on] = np.maximum(mat[on] * (mat[on] >= ASPHALT), road.paint(s[on], t[on]))
        mat[on_any & (mat < ASPHALT)] = ASPHALT
        return mat


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Index ranges [a, b) of consecutive True values."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2], edges[1::2], strict=True))


def _inside_others(pts: np.ndarray, others: list[Road], margin: float) -> np.ndarray:
    """Whether each world point [N, 2] lies on any of the other roads: bool [N]."""
    inside = np.zeros(len(pts), dtype=bool)
    for other in others:
        inside |= other.on_road(*other.local(pts), margin=margin)
    return inside


def _edge_entry(road: Road, t_edge: float, others: list[Road], s_out: float, s_in: float) -> np.ndarray:
    """Where the edge at ``t_edge`` enters another road between s_out (off every other road) and
    s_in (on one): world point [1, 2], by bisection to well under a millimetre."""
    at = lambda s: road.world(np.array([s]), np.array([t_edge]))  # noqa: E731
    for _ in range(40):
        mid = (s_out + s_in) / 2
        if _inside_others(at(mid), others, margin=0.0)[0]:
            s_in = mid
        else:
            s_out = mid
    return at(s_out)


def map_elements(road_map: RoadMap, step: float = 1.0) -> list[Polyline]:
    """The map labels in the world frame: painted dividers, crossing outlines and kerbs.

    Dividers stop where markings stop (junction interiors); a road's kerb stops where it runs
    inside another road, so a junction's kerbs are the corners a driver sees.
    """
    out: list[Polyline] = []
    for i, road in enumerate(road_map.roads):
        s = np.arange(0.0, road.length + 1e-9, step)
        others = [r for j, r in enumerate(road_map.roads) if j != i]
        quiet = road.in_quiet(s)
        for t0, _dashed, _yellow in road.line_offsets():
            for a, b in _runs(~quiet):
                if b - a >= 2:
                    out.append(Polyline(DIVIDER, road.world(s[a:b], np.full(b - a, t0))))
        # a kerb is sampled at the step and at the road's end, and each piece runs on to the exact
        # point where its edge enters another road, so that a junction's kerbs meet at the corner
        sk = s if road.length - s[-1] <= 1e-6 else np.append(s, road.length)
        for t_edge in (road.t_right, road.t_left):
            pts = road.world(sk, np.full(len(sk), t_edge))
            inside = _inside_others(pts, others, margin=-0.05)
            on_other = _inside_others(pts, others, margin=0.0)
            for a, b in _runs(~inside):
                while a < b and on_other[a]:  # a sample on another road's very edge is no kerb
                    a += 1
                while b > a and on_other[b - 1]:
                    b -= 1
                if b - a < 2:
                    continue
                piece = [pts[a:b]]
                if a > 0:
                    piece.insert(0, _edge_entry(road, t_edge, others, sk[a], sk[a - 1]))
                if b < len(sk):
                    piece.append(_edge_entry(road, t_edge, others, sk[b - 1], sk[b]))
                out.append(Polyline(BOUNDARY, np.vstack(piece)))
        for s_cap, closed in ((0.0, road.closed_start), (road.length, road.closed_end)):
            if closed:
                t = np.linspace(road.t_right, road.t_left, 12)
                out.append(Polyline(BOUNDARY, road.world(np.full(len(t), s_cap), t)))
        lanes_r, lanes_l = -road.lanes_fwd * road.lane_width, road.lanes_bwd * road.lane_width
        for sc in road.crossings:
            h = CROSSING_WIDTH / 2
            ss = np.array([sc - h, sc + h, sc + h, sc - h, sc - h])
            tt = np.array([lanes_r, lanes_r, lanes_l, lanes_l, lanes_r])
            out.append(Polyline(PED_CROSSING, road.world(ss, tt)))
    return out
