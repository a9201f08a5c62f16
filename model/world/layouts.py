"""Road layouts around the ego and the lane-level routes that traffic follows on them.

Five layouts: a straight road, a curve, a 4-way crossing, a T junction and a dead end. Each is
built from straight or arc roads (``roads.py``) in a world frame where the ego's road runs
along +x; routes are lane centre lines joined through junctions by tangent arcs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.world.classes import LEFT, RIGHT, STRAIGHT
from model.world.paths import Path, concat
from model.world.roads import CROSSING_WIDTH, CURB_WIDTH, ArcRoad, Road, RoadMap, StraightRoad, wrap_angle

LAYOUTS: tuple[str, ...] = ("straight", "curve", "cross", "tee", "dead_end")
HALF = 200.0  # m, half the length of the long roads; the junction sits at the world origin


@dataclass(frozen=True)
class Route:
    """A lane-level path. ``junction`` is the s interval spent inside the junction, if any."""

    path: Path
    road: int  # the road it starts on
    forward: bool  # starts on a lane driving along +s of that road
    lane: int
    turn: int = STRAIGHT
    arm: int = -1  # the junction arm it enters from
    junction: tuple[float, float] | None = None


@dataclass(frozen=True)
class Layout:
    kind: str
    road_map: RoadMap
    routes: tuple[Route, ...]
    crossings: tuple[tuple[np.ndarray, np.ndarray], ...]  # pedestrian lines, kerb to kerb + walk-in
    parking: tuple[tuple[float, float, float], ...]  # (x, y, yaw) slots on wide shoulders
    dead_end_x: float | None = None  # world x of the kerb that closes the ego's road


def _cross_section(rng: np.random.Generator, lanes: int | None = None, dashed: bool | None = None) -> dict:
    n = int(lanes or rng.choice([1, 2, 3], p=[0.45, 0.4, 0.15]))
    return dict(
        lanes_fwd=n,
        lanes_bwd=n,
        lane_width=float(rng.uniform(3.0, 3.7)),
        shoulder=float(rng.uniform(0.3, 2.6)),
        center_dashed=bool(rng.random() < 0.8) if dashed is None else dashed,
    )


def lane_line(road: Road, lane: int, forward: bool, s_from: float, s_to: float) -> np.ndarray:
    """Lane centre points [N, 2] from s_from to s_to (travel order)."""
    n = max(2, int(abs(s_to - s_from) / 2.0) + 1)
    s = np.linspace(s_from, s_to, n)
    return road.world(s, np.full(n, road.lane_center_t(lane, forward)))


def _connector(p1, h1, p2, h2) -> np.ndarray:
    """Points from p1 (heading h1) to p2 (heading h2): straight, or a tangent arc for a turn."""
    d1 = np.array([np.cos(h1), np.sin(h1)])
    d2 = np.array([np.cos(h2), np.sin(h2)])
    delta = wrap_angle(h2 - h1)
    if abs(delta) < 0.3:
        return np.stack([p1, p2])
    a, b = np.linalg.solve(np.stack([d1, d2], axis=1), p2 - p1)  # p1 + a d1 = p2 - b d2
    r = min(a, b)
    t1, t2 = p1 + (a - r) * d1, p2 - (b - r) * d2
    side = 1.0 if delta > 0 else -1.0
    center = t1 + side * r * np.array([-d1[1], d1[0]])
    start = np.arctan2(*(t1 - center)[::-1])
    angles = start + side * np.linspace(0.0, abs(delta), 16)
    arc = center + r * np.stack([np.cos(angles), np.sin(angles)], axis=1)
    return concat(np.stack([p1, t1]), arc, np.stack([t2, p2]))


def _through_routes(roads: tuple[Road, ...], idx: int) -> list[Route]:
    road = roads[idx]
    routes = []
    for lane in range(road.lanes_fwd):
        routes.append(Route(Path.from_points(lane_line(road, lane, True, 0.0, road.length)), idx, True, lane))
    for lane in range(road.lanes_bwd):
        routes.append(
            Route(Path.from_points(lane_line(road, lane, False, road.length, 0.0)), idx, False, lane)
        )
    return routes


def _junction_routes(roads: tuple[Road, ...], arms: list[tuple[int, int]]) -> list[Route]:
    """Every movement between junction arms; an arm is (road index, side), side -1 meaning the
    part of the road below its quiet interval, +1 above it."""

    def edge(arm):
        road, side = roads[arm[0]], arm[1]
        lo, hi = road.quiet[0]
        return road, (lo if side < 0 else hi)

    routes = []
    for i, arm_in in enumerate(arms):
        road_in, s_in = edge(arm_in)
        fwd_in = arm_in[1] < 0  # traffic drives towards the junction along +s on the low side
        h_in = road_in.heading(s_in) + (0.0 if fwd_in else np.pi)
        for j, arm_out in enumerate(arms):
            if i == j:
                continue
            road_out, s_out = edge(arm_out)
            fwd_out = arm_out[1] > 0
            h_out = road_out.heading(s_out) + (0.0 if fwd_out else np.pi)
            delta = wrap_angle(h_out - h_in)
            turn = STRAIGHT if abs(delta) < 0.3 else (LEFT if delta > 0 else RIGHT)
            n_in = road_in.lanes_fwd if fwd_in else road_in.lanes_bwd
            n_out = road_out.lanes_fwd if fwd_out else road_out.lanes_bwd
            if turn == STRAIGHT:
                pairs = [(k, min(k, n_out - 1)) for k in range(n_in)]
            elif turn == LEFT:
                pairs = [(0, 0)]
            else:
                pairs = [(n_in - 1, n_out - 1)]
            for k_in, k_out in pairs:
                inc = lane_line(road_in, k_in, fwd_in, 0.0 if fwd_in else road_in.length, s_in)
                out = lane_line(road_out, k_out, fwd_out, s_out, road_out.length if fwd_out else 0.0)
                conn = _connector(inc[-1], h_in, out[0], h_out)
                path = Path.from_points(concat(inc, conn, out))
                a = Path.from_points(inc).length
                b = a + Path.from_points(conn).length
                routes.append(Route(path, arm_in[0], fwd_in, k_in, turn, i, (a, b)))
    return routes


def _ped_line(road: Road, s: float) -> tuple[np.ndarray, np.ndarray]:
    """Kerb-to-kerb pedestrian line at s, starting 1 m onto each sidewalk."""
    a = road.world(s, road.t_right - CURB_WIDTH - 1.0)
    b = road.world(s, road.t_left + CURB_WIDTH + 1.0)
    return a, b


def _parking(road: Road, s_ranges: list[tuple[float, float]], rng) -> list[tuple[float, float, float]]:
    if road.shoulder < 2.0:
        return []
    slots = []
    for a, b in s_ranges:
        for s in np.arange(a, b, 6.5):
            t = road.t_right + 1.0
            x, y = road.world(s, t)
            slots.append((float(x), float(y), float(road.heading(s))))
    rng.shuffle(slots)
    return slots


def build_layout(
    kind: str,
    rng: np.random.Generator,
    ego_s: float = HALF - 40.0,
    lanes: int | None = None,
    dashed: bool | None = None,
    shoulder: float | None = None,
) -> Layout:
    """A layout of the given kind; the ego's road is road 0 with its forward lanes along +x.

    ``ego_s`` is where on road 0 the ego will be near the scene's key moment; mid-block
    crossings are placed relative to it. ``lanes``, ``dashed``, ``shoulder`` fix the ego road's
    cross-section where a scenario needs it.
    """
    a_sec = _cross_section(rng, lanes, dashed)
    if shoulder is not None:
        a_sec["shoulder"] = shoulder
    if kind in ("straight", "curve", "dead_end"):
        crossings = ()
        if kind != "dead_end" and rng.random() < 0.5:
            crossings = (float(ego_s + rng.uniform(15.0, 70.0)),)
        if kind == "straight":
            road = StraightRoad(length=2 * HALF, origin=(-HALF, 0.0), yaw=0.0, crossings=crossings, **a_sec)
        elif kind == "curve":
            radius = float(rng.uniform(35.0, 150.0))
            length = min(2 * HALF, 1.4 * np.pi * radius)
            turn = int(rng.choice([-1, 1]))
            # s = length/2 sits at the world origin heading +x
            start = -np.pi / 2 * turn - turn * length / (2 * radius)
            center = (0.0, turn * radius)
            road = ArcRoad(
                length=length,
                center=center,
                radius=radius,
                start_angle=start,
                turn=turn,
                crossings=crossings,
                **a_sec,
            )
        else:
            end = float(HALF + rng.uniform(10.0, 40.0))
            road = StraightRoad(length=end, origin=(-HALF, 0.0), yaw=0.0, closed_end=True, **a_sec)
        roads = (road,)
        routes = _through_routes(roads, 0)
        ped = tuple(_ped_line(road, s) for s in crossings)
        park = _parking(road, [(20.0, road.length - 20.0)], rng)
        rm = RoadMap(roads=roads, kind=kind)
        return Layout(
            kind,
            rm,
            tuple(routes),
            ped,
            tuple(park),
            dead_end_x=(road.length - HALF) if kind == "dead_end" else None,
        )

    # Junctions: road 0 along x through the origin, road 1 along y.
    b_sec = {**_cross_section(rng)}
    road_b0 = StraightRoad(length=2 * HALF, origin=(0.0, -HALF), yaw=np.pi / 2, **b_sec)
    road_a0 = StraightRoad(length=2 * HALF, origin=(-HALF, 0.0), yaw=0.0, **a_sec)
    # Quiet intervals: where each road lies inside the other.
    qa = (HALF - road_b0.t_left, HALF - road_b0.t_right)  # road b's t > 0 lies at x < 0
    qb = (HALF + road_a0.t_right, HALF + road_a0.t_left)
    gap = CROSSING_WIDTH / 2 + 1.0
    cross_a = tuple(s for s in (qa[0] - gap, qa[1] + gap) if rng.random() < 0.6)
    cross_b = tuple(s for s in (qb[0] - gap, qb[1] + gap) if rng.random() < 0.6)
    if kind == "cross":
        road_a = StraightRoad(
            length=2 * HALF, origin=(-HALF, 0.0), yaw=0.0, quiet=(qa,), crossings=cross_a, **a_sec
        )
        arms = [(0, -1), (0, 1), (1, -1), (1, 1)]
    else:  # tee: road 0 ends in the middle of road 1
        road_a = StraightRoad(
            length=HALF,
            origin=(-HALF, 0.0),
            yaw=0.0,
            quiet=((qa[0], HALF),),
            crossings=tuple(s for s in cross_a if s < qa[0]),
            **a_sec,
        )
        arms = [(0, -1), (1, -1), (1, 1)]
    road_b = StraightRoad(
        length=2 * HALF, origin=(0.0, -HALF), yaw=np.pi / 2, quiet=(qb,), crossings=cross_b, **b_sec
    )
    roads = (road_a, road_b)
    routes = _junction_routes(roads, arms)
    ped = tuple(_ped_line(road_a, s) for s in road_a.crossings) + tuple(_ped_line(road_b, s) for s in cross_b)
    park = _parking(road_a, [(20.0, qa[0] - 12.0)], rng) + _parking(road_b, [(20.0, qb[0] - 12.0)], rng)
    rm = RoadMap(roads=roads, kind=kind)
    return Layout(kind, rm, tuple(routes), ped, tuple(park))
