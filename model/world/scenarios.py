"""Scenario builders: a layout, its traffic and the ego, set up so that one thing happens.

Each builder returns the pieces of a ``Setup``; ``scenes.py`` runs it and keeps the scene only if
the expert's drive is collision-free and on the road. ``key`` times the event the labelled window
must show (a brake, a step-out, a turn), found after the run from the ego's events when the
builder cannot know it in advance.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from model.world.classes import (
    AGENT_SIZES,
    BARRIER,
    BUS,
    CAR,
    CYCLIST,
    LEFT,
    PEDESTRIAN,
    RIGHT,
    STRAIGHT,
    TRUCK,
)
from model.world.expert import Ego
from model.world.layouts import HALF, Layout, Route, build_layout
from model.world.paths import Path
from model.world.roads import CURB_WIDTH
from model.world.traffic import Agent, Idm, speed_cap


@dataclass
class Setup:
    scenario: str
    layout: Layout
    ego: Ego
    agents: list[Agent] = field(default_factory=list)
    duration: float = 24.0
    key: float | None = None  # time of the event the labelled window must contain
    key_event: str | None = None  # or the name of the ego event whose start is the key


def _size(cls: int, rng) -> tuple[float, float, float]:
    return tuple(float(rng.uniform(lo, hi)) for lo, hi in AGENT_SIZES[cls])


def _vehicle_cls(rng) -> int:
    return int(rng.choice([CAR, TRUCK, BUS], p=[0.8, 0.13, 0.07]))


def _ego_routes(layout: Layout, turn: int | None = None) -> list[Route]:
    routes = [r for r in layout.routes if r.road == 0 and r.forward]
    if turn is not None:
        routes = [r for r in routes if r.turn == turn]
    return routes


def _make_ego(route: Route, s: float, v: float, rng, v0: float | None = None) -> Ego:
    ego = Ego(route=route, s=s, v=v)
    ego.idm = Idm(
        v0=v0 or float(rng.uniform(9.0, 13.5)), a=1.6, b=2.5, T=float(rng.uniform(1.0, 1.5)), s0=3.0
    )
    ego.v_cap = speed_cap(route, ego.idm.v0)
    return ego


def _free(xy, placed: list[np.ndarray], clearance: float) -> bool:
    return all(np.linalg.norm(xy - p) > clearance for p in placed)


def _driver(route: Route, s: float, cls: int, rng, v0: float | None = None, **kw) -> Agent:
    size = _size(cls, rng)
    v0 = v0 if v0 is not None else float(rng.uniform(6.0, 12.5)) * (0.9 if cls in (TRUCK, BUS) else 1.0)
    lateral = 0.0
    if cls == CYCLIST:
        v0 = float(rng.uniform(3.5, 6.0))
        lateral = -(3.0 / 2 - 0.6)  # near the kerb on its right
    a = Agent(
        cls=cls,
        size=size,
        route=route,
        s=s,
        lateral=lateral,
        idm=Idm(v0=v0, a=float(rng.uniform(1.0, 2.0)), b=2.5, T=float(rng.uniform(1.0, 1.8))),
        parts_seed=int(rng.integers(1 << 30)),
        **kw,
    )
    a.v_cap = speed_cap(route, v0)
    a.v = float(min(v0, np.interp(s, route.path.s, a.v_cap))) if "v" not in kw else kw["v"]
    return a


def add_traffic(setup: Setup, rng, n: int, avoid_ego_lane: bool = True) -> None:
    """Background vehicles and cyclists on the layout's routes, spaced apart at the start."""
    ego = setup.ego
    ego_xy = np.array(ego.route.path.pose(ego.s)[0])
    placed = [ego_xy] + [np.array(a.route.path.pose(a.s)[0]) for a in setup.agents if a.route is not None]
    # nobody but the ego drives into a dead end
    routes = [r for r in setup.layout.routes if setup.layout.kind != "dead_end" or not r.forward]
    for _ in range(n * 8):
        if n <= 0 or not routes:
            break
        route = routes[int(rng.integers(len(routes)))]
        start_max = route.junction[0] - 8.0 if route.junction else route.path.length - 60.0
        s = float(rng.uniform(20.0, max(21.0, start_max)))
        xy = route.path.pose(s)[0]
        if np.linalg.norm(xy - ego_xy) > 110.0 or not _free(xy, placed, 12.0):
            continue
        same_lane = (
            route.road == ego.route.road
            and route.forward == ego.route.forward
            and route.lane == ego.route.lane
        )
        if avoid_ego_lane and same_lane:
            continue
        road = setup.layout.road_map.roads[route.road]
        outermost = route.lane == (road.lanes_fwd if route.forward else road.lanes_bwd) - 1
        cls = CYCLIST if outermost and route.turn == STRAIGHT and rng.random() < 0.12 else _vehicle_cls(rng)
        setup.agents.append(_driver(route, s, cls, rng))
        placed.append(xy)
        n -= 1


def add_roadside(setup: Setup, rng, parked: float = 0.5, walkers: int = 4, barriers: int = 2) -> None:
    """Parked cars on wide shoulders, pedestrians on the sidewalks, barriers at the kerb."""
    lay = setup.layout
    ego_xy = np.array(setup.ego.route.path.pose(setup.ego.s)[0])
    for x, y, yaw in lay.parking:
        if rng.random() < parked and np.hypot(x - ego_xy[0], y - ego_xy[1]) < 70.0:
            setup.agents.append(
                Agent(cls=CAR, size=_size(CAR, rng), pose=(x, y, yaw), parts_seed=int(rng.integers(1 << 30)))
            )
    for road in lay.road_map.roads:
        s_ego, _ = road.local(ego_xy[None])
        for _ in range(int(rng.integers(0, walkers + 1))):
            side = rng.choice([-1, 1])
            t = (road.t_right - CURB_WIDTH - 1.2) if side < 0 else (road.t_left + CURB_WIDTH + 1.2)
            s0 = float(np.clip(s_ego[0] + rng.uniform(-35, 45), 2.0, road.length - 30.0))
            direction = rng.choice([-1, 1])
            s = s0 + direction * np.linspace(0.0, 25.0, 26)
            pts = road.world(s, np.full(len(s), t))
            if lay.road_map.drivable(pts, margin=0.3).any():
                continue  # this stretch of sidewalk crosses a junction
            setup.agents.append(
                Agent(
                    cls=PEDESTRIAN,
                    size=_size(PEDESTRIAN, rng),
                    walk=Path.from_points(pts),
                    idm=Idm(v0=float(rng.uniform(0.9, 1.6))),
                    start_at=float(rng.uniform(0, 3)),
                )
            )
        for _ in range(int(rng.integers(0, barriers + 1))):
            side = rng.choice([-1, 1])
            t = (road.t_right - CURB_WIDTH - 0.5) if side < 0 else (road.t_left + CURB_WIDTH + 0.5)
            s = float(np.clip(s_ego[0] + rng.uniform(-25, 40), 1.0, road.length - 1.0))
            x, y = road.world(s, t)
            if lay.road_map.drivable(np.array([[x, y]]), margin=0.6)[0]:
                continue
            setup.agents.append(
                Agent(
                    cls=BARRIER,
                    size=_size(BARRIER, rng),
                    pose=(float(x), float(y), float(road.heading(s))),
                    parts_seed=int(rng.integers(1 << 30)),
                )
            )


def _crossing_walker(layout: Layout, line, rng, start_at: float, reckless: bool) -> Agent:
    a, b = line
    if rng.random() < 0.5:
        a, b = b, a
    pts = np.stack([a + (b - a) * u for u in np.linspace(0.0, 1.0, 30)])
    return Agent(
        cls=PEDESTRIAN,
        size=_size(PEDESTRIAN, rng),
        walk=Path.from_points(pts),
        idm=Idm(v0=float(rng.uniform(1.0, 1.7))),
        start_at=start_at,
        reckless=reckless,
        crossing=True,
    )


def build_setup(scenario: str, rng: np.random.Generator) -> Setup:
    """A fresh scenario of the given name, randomised by ``rng``."""
    straightish = "straight" if rng.random() < 0.6 else "curve"
    if scenario in ("cruise", "follow", "lead_braking"):
        layout = build_layout(straightish if rng.random() < 0.85 else "cross", rng)
        route = rng.choice(_ego_routes(layout, STRAIGHT))
        s = HALF - float(rng.uniform(60.0, 110.0))
        v0 = float(rng.uniform(9.0, 13.5))
        ego = _make_ego(route, s, float(rng.uniform(0.6, 1.0)) * v0, rng, v0)
        setup = Setup(scenario, layout, ego)
        if scenario != "cruise":
            gap = float(rng.uniform(14.0, 32.0))
            lead_v0 = v0 * float(rng.uniform(0.55, 0.9)) if scenario == "follow" else v0 * 0.95
            kw = {}
            if scenario == "lead_braking":
                kw = dict(brake_at=float(rng.uniform(4.0, 10.0)), brake_decel=float(rng.uniform(2.5, 5.0)))
                if rng.random() < 0.5:
                    kw["resume_at"] = kw["brake_at"] + float(rng.uniform(3.0, 6.0))
                setup.key = kw["brake_at"]
            lead = _driver(route, s + gap + 3.0, _vehicle_cls(rng), rng, v0=lead_v0, **kw)
            lead.v = min(ego.v, lead_v0)
            setup.agents.append(lead)
        add_traffic(setup, rng, int(rng.integers(3, 11)))
    elif scenario == "pedestrian_crossing":
        kind = straightish if rng.random() < 0.6 else rng.choice(["cross", "tee"])
        layout = build_layout(kind, rng, ego_s=HALF - 80.0)
        turn = STRAIGHT if kind != "tee" else int(rng.choice([LEFT, RIGHT]))
        route = rng.choice(_ego_routes(layout, turn))
        ahead = [(float(route.path.project(0.5 * (p + q)[None])[0][0]), (p, q)) for p, q in layout.crossings]
        ahead = [
            (s_c, ln)
            for s_c, ln in ahead
            if 80.0 < s_c < HALF + 20.0
            and abs(float(route.path.project(0.5 * (ln[0] + ln[1])[None])[1][0])) < 4.0
        ]
        if not ahead or kind in ("straight", "curve") and rng.random() < 0.3:  # jaywalking
            road = layout.road_map.roads[0]
            s_c = HALF - float(rng.uniform(20.0, 60.0))
            sr, _ = road.local(route.path.pose(s_c)[0][None])
            ahead = [
                (
                    s_c,
                    (
                        road.world(sr[0], road.t_right - CURB_WIDTH - 1.0),
                        road.world(sr[0], road.t_left + CURB_WIDTH + 1.0),
                    ),
                )
            ]
        s_c, line = ahead[int(rng.integers(len(ahead)))]
        reckless = bool(rng.random() < 0.4)
        v = float(rng.uniform(6.0, 11.0))
        arrive = float(rng.uniform(7.0, 11.0))  # when the ego would reach the crossing unhindered
        ego = _make_ego(route, max(5.0, s_c - v * arrive), v, rng)
        setup = Setup(scenario, layout, ego)
        for k in range(int(rng.integers(1, 4))):
            lead = rng.uniform(2.0, 4.5) if reckless else rng.uniform(4.5, 9.0)
            start = max(0.3, arrive - float(lead)) + 1.2 * k
            setup.agents.append(_crossing_walker(layout, line, rng, start, reckless))
        setup.key_event = "walker"
        add_traffic(setup, rng, int(rng.integers(3, 11)))
    elif scenario == "turning":
        layout = build_layout(str(rng.choice(["cross", "tee"])), rng)
        route = rng.choice(_ego_routes(layout, int(rng.choice([LEFT, RIGHT]))))
        s = route.junction[0] - float(rng.uniform(20.0, 55.0))
        ego = _make_ego(route, s, float(rng.uniform(4.0, 9.0)), rng)
        setup = Setup(scenario, layout, ego, key_event="junction")
        add_traffic(setup, rng, int(rng.integers(3, 11)))
    elif scenario == "overtake":
        layout = build_layout("straight", rng, lanes=1, dashed=True)
        route = _ego_routes(layout)[0]
        s = HALF - 80.0
        ego = _make_ego(route, s, float(rng.uniform(5.0, 10.0)), rng)
        setup = Setup(scenario, layout, ego, key_event="overtake", duration=30.0)
        cls = int(rng.choice([CAR, TRUCK, BUS], p=[0.6, 0.3, 0.1]))
        haz = _driver(route, s + float(rng.uniform(45.0, 80.0)), cls, rng, v0=0.0, hazard=True, v=0.0)
        haz.lateral = float(rng.uniform(-0.4, 0.0))
        setup.agents.append(haz)
        add_traffic(setup, rng, int(rng.integers(0, 4)))
    elif scenario == "resume_from_stop":
        layout = build_layout(straightish if rng.random() < 0.7 else "cross", rng)
        route = rng.choice(_ego_routes(layout, STRAIGHT))
        s = HALF - float(rng.uniform(60.0, 100.0))
        ego = _make_ego(route, s, 0.0, rng)
        setup = Setup(scenario, layout, ego)
        go = float(rng.uniform(2.5, 9.0))
        lead = _driver(
            route, s + float(rng.uniform(6.8, 9.0)) + 2.5, _vehicle_cls(rng), rng, start_at=go, v=0.0
        )
        lead.v = 0.0
        setup.agents.append(lead)
        setup.key = go + 0.5
        add_traffic(setup, rng, int(rng.integers(2, 9)))
    elif scenario == "three_point_turn":
        layout = build_layout("dead_end", rng, lanes=1, shoulder=float(rng.uniform(0.9, 2.6)))
        route = _ego_routes(layout)[0]
        back = [r for r in layout.routes if not r.forward and r.lane == 0][0]
        end_s = layout.road_map.roads[0].length
        ego = _make_ego(route, end_s - float(rng.uniform(30.0, 55.0)), float(rng.uniform(3.0, 7.0)), rng)
        ego.turn_at_dead_end, ego.return_route = True, back
        ego.v_cap = np.minimum(ego.v_cap, np.interp(route.path.s, [0, end_s - 30, end_s], [20, 6, 2]))
        setup = Setup(scenario, layout, ego, key_event="three_point_turn", duration=45.0)
        road = layout.road_map.roads[0]
        for t in np.linspace(road.t_right + 0.8, road.t_left - 0.8, 3):
            x, y = road.world(end_s + 0.5, t)
            setup.agents.append(
                Agent(
                    cls=BARRIER,
                    size=_size(BARRIER, rng),
                    pose=(float(x), float(y), np.pi / 2),
                    parts_seed=int(rng.integers(1 << 30)),
                )
            )
    else:
        raise ValueError(f"unknown scenario {scenario!r}")
    add_roadside(setup, rng)
    return setup
