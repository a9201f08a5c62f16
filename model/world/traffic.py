"""Traffic participants and the rules they follow: IDM car-following, yielding, walking.

Every moving thing but the ego is an ``Agent``: vehicles and cyclists drive along a route with
the Intelligent Driver Model; pedestrians walk along a line and wait at the kerb for traffic
unless they are ``reckless``; parked cars and barriers stand still. Schedules (brake at t,
start at t) make the lead-braking and resume-from-stop scenarios.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from model.world.classes import PEDESTRIAN
from model.world.layouts import Route
from model.world.paths import Path

DT = 0.1  # s, simulation step (keyframes every 5 steps)


@dataclass
class Idm:
    """Intelligent Driver Model parameters (Treiber et al.)."""

    v0: float = 12.0  # desired speed, m/s
    a: float = 1.5  # max acceleration, m/s^2
    b: float = 2.5  # comfortable deceleration, m/s^2
    T: float = 1.3  # time headway, s
    s0: float = 2.5  # standstill gap, m

    def accel(self, v, v_cap, gap, dv) -> np.ndarray:
        """Acceleration for speed v, speed cap, gap to the leader (inf if none) and closing speed dv."""
        v_des = np.maximum(np.minimum(self.v0, v_cap), 0.1)
        s_star = self.s0 + np.maximum(0.0, v * self.T + v * dv / (2 * np.sqrt(self.a * self.b)))
        free = 1.0 - (v / v_des) ** 4
        inter = np.where(np.isfinite(gap), (s_star / np.maximum(gap, 0.1)) ** 2, 0.0)
        return np.clip(self.a * (free - inter), -8.0, self.a)


@dataclass
class Agent:
    cls: int
    size: tuple[float, float, float]  # length, width, height
    route: Route | None = None  # drivers
    walk: Path | None = None  # pedestrians
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)  # static agents, and the current pose
    s: float = 0.0
    v: float = 0.0
    lateral: float = 0.0  # offset from the lane centre (cyclists ride near the kerb)
    idm: Idm = field(default_factory=Idm)
    start_at: float = 0.0  # holds still until then
    brake_at: float | None = None  # lead braking: brakes to a stop from then
    brake_decel: float = 4.0
    resume_at: float | None = None  # ... and drives off again from then
    hazard: bool = False  # broken down in its lane: never moves (the overtake target)
    reckless: bool = False  # a pedestrian who steps out without looking
    crossing: bool = False  # a pedestrian set to cross the ego's road (the scenario's event)
    arrived: float | None = None  # time it queued at its junction
    v_cap: np.ndarray | None = None
    parts_seed: int = 0

    @property
    def moving(self) -> bool:
        return self.route is not None or self.walk is not None

    @property
    def half_length(self) -> float:
        return self.size[0] / 2


def speed_cap(route: Route, v_max: float) -> np.ndarray:
    """Per-vertex speed cap: gentle on curves and through junctions."""
    cap = route.path.speed_cap(v_max, a_lat=2.0, decel=2.0)
    if route.junction is not None:
        a, b = route.junction
        inside = (route.path.s >= a - 5.0) & (route.path.s <= b)
        cap = np.where(inside, np.minimum(cap, 7.0), cap)
        # brake ahead of the junction's cap too
        for k in range(len(cap) - 2, -1, -1):
            cap[k] = min(cap[k], np.sqrt(cap[k + 1] ** 2 + 2 * 2.0 * 0.5))
    return cap


@dataclass(frozen=True)
class Snapshot:
    """Everything on the road at one instant, for leader search: centres [K, 2], yaw [K],
    velocity [K, 2], length [K], width [K], and whether each is a pedestrian [K]."""

    xy: np.ndarray
    yaw: np.ndarray
    vel: np.ndarray
    length: np.ndarray
    width: np.ndarray
    walker: np.ndarray


def leader(
    path: Path,
    s_front: float,
    s_back: float,
    width: float,
    snap: Snapshot,
    exclude: int,
    lateral_at=None,
    horizon: float = 60.0,
) -> tuple[float, float]:
    """Gap [m] and along-path speed of the nearest thing ahead in this path's corridor.

    ``lateral_at(s)`` gives the follower's planned lateral offset (the ego overtaking); the
    corridor follows it. Pedestrians count where they are and where they will be in 1-3 s,
    so drivers stop for someone about to step in front of them.
    """
    keep = np.ones(len(snap.xy), dtype=bool)
    if exclude >= 0:
        keep[exclude] = False
    pts = [snap.xy[keep]]
    vel, yaw = snap.vel[keep], snap.yaw[keep]
    length, width_o, walker = snap.length[keep], snap.width[keep], snap.walker[keep]
    n = len(pts[0])
    for tau in (1.0, 2.0, 3.0):
        pts.append(pts[0][walker] + vel[walker] * tau)
    xy = np.concatenate(pts)
    if len(xy) == 0:
        return np.inf, 0.0
    idx = np.concatenate([np.arange(n)] + [np.flatnonzero(walker)] * 3)
    predicted = np.arange(len(xy)) >= n
    here = path.pose(s_front)[0]
    near = ((xy - here) ** 2).sum(-1) < (horizon + 15.0) ** 2
    if not near.any():
        return np.inf, 0.0
    xy, idx, predicted = xy[near], idx[near], predicted[near]
    s_o, lat = path.project(xy, s_back - 5.0, s_front + horizon + 10.0)
    if lateral_at is not None:
        lat = lat - lateral_at(s_o)
    dyaw = yaw[idx] - np.interp(s_o, path.s, path.yaw)
    half_along = np.abs(length[idx] / 2 * np.cos(dyaw)) + np.abs(width_o[idx] / 2 * np.sin(dyaw))
    half_lat = np.abs(length[idx] / 2 * np.sin(dyaw)) + np.abs(width_o[idx] / 2 * np.cos(dyaw))
    gap = s_o - half_along - s_front
    ok = (np.abs(lat) < width / 2 + half_lat + 0.4) & (s_o > s_back) & (gap < horizon)
    ok &= s_o < path.length  # projections past the path's end are off it
    if not ok.any():
        return np.inf, 0.0
    k = np.flatnonzero(ok)[np.argmin(gap[ok])]
    yaw_k = np.interp(s_o[k], path.s, path.yaw)
    tangent = np.array([np.cos(yaw_k), np.sin(yaw_k)])
    v_lead = 0.0 if predicted[k] else float(vel[idx[k]] @ tangent)
    return float(gap[k]), max(v_lead, 0.0)


def walker_may_step(agent: Agent, drivers_xy: np.ndarray, drivers_vel: np.ndarray) -> bool:
    """A careful pedestrian at the kerb steps out only if no vehicle reaches them within 4 s."""
    xy, yaw = agent.walk.pose(agent.s + 2.0)
    for p, u in zip(drivers_xy, drivers_vel, strict=True):
        d = xy - p
        dist = np.linalg.norm(d)
        speed = np.linalg.norm(u)
        closing = float(u @ d) / max(dist, 1e-6)
        if dist < 6.0 or (closing > 0.5 and dist / max(speed, 0.1) < 4.0 and dist < 45.0):
            return False
    return True


def is_walker(a: Agent) -> bool:
    return a.cls == PEDESTRIAN
