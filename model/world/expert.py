"""The ego expert: the demonstrations the planners imitate.

It follows its route with IDM, yields at junctions and to pedestrians, overtakes a broken-down
vehicle through the oncoming lane when that lane is clear (and waits behind it when not), and
turns around at a dead end with a three-point turn driven as a kinematic bicycle. Its future is
collision-free and inside the kerbs by construction; ``scenes.py`` rejects the rare scene where
the construction fails, and the tests check it over hundreds of seeds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from model.world.classes import EGO_LENGTH, EGO_REAR_OVERHANG, EGO_WHEELBASE, EGO_WIDTH
from model.world.geometry import ego_corners
from model.world.layouts import Route
from model.world.paths import Path
from model.world.roads import RoadMap, wrap_angle
from model.world.traffic import DT, Idm, Snapshot, leader, speed_cap

FRONT = EGO_LENGTH - EGO_REAR_OVERHANG  # rear axle to front bumper
MAX_STEER = np.deg2rad(33.0)
TURN_SPEED = 1.4  # m/s during the three-point turn
BORROWED_REACH = 3.5  # m past the pass offset in which oncoming traffic must be clear (a lane)


def _smooth(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3 - 2 * u)


@dataclass
class LateralPlan:
    """Lateral offset from the route as a function of s: ramps out, holds, ramps back."""

    s0: float
    s1: float
    s2: float
    s3: float
    offset: float

    def __call__(self, s):
        s = np.asarray(s, dtype=np.float64)
        up = _smooth((s - self.s0) / max(self.s1 - self.s0, 1e-6))
        down = 1.0 - _smooth((s - self.s2) / max(self.s3 - self.s2, 1e-6))
        return self.offset * np.minimum(up, down)


@dataclass
class Ego:
    route: Route
    s: float
    v: float
    idm: Idm = field(default_factory=lambda: Idm(v0=11.0, a=1.6, b=2.5, T=1.2, s0=3.0))
    v_cap: np.ndarray | None = None
    plan: LateralPlan | None = None
    # three-point turn
    turn_at_dead_end: bool = False
    return_route: Route | None = None
    phase: int = -1  # -1 driving the route; 0.. manoeuvre phases; 99 done
    pose: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pause: float = 0.0
    accel: float = 0.0
    arrived: float | None = None
    events: dict = field(default_factory=dict)  # name -> [t_start, t_end]

    def lateral(self, s):
        return np.zeros(np.shape(s)) if self.plan is None else self.plan(s)

    def route_pose(self) -> tuple[float, float, float]:
        path = self.route.path
        lat = float(self.lateral(self.s))
        (x, y), yaw = path.offset_pose(self.s, lat)
        if self.plan is not None:  # heading follows the lateral ramp
            dl = (self.lateral(self.s + 0.5) - self.lateral(self.s - 0.5)) / 1.0
            yaw = yaw + np.arctan(dl)
        return float(x), float(y), float(wrap_angle(yaw))

    def mark(self, name: str, t: float) -> None:
        span = self.events.setdefault(name, [t, t])
        span[1] = t


def plan_overtake(ego: Ego, snap: Snapshot, hazard: int, t: float) -> LateralPlan | None:
    """A pass around the stopped vehicle ``hazard`` if the oncoming lane stays clear meanwhile."""
    path = ego.route.path
    s_obs, lat_obs = path.project(snap.xy[hazard : hazard + 1])
    s_obs, lat_obs = float(s_obs[0]), float(lat_obs[0])
    half_len = snap.length[hazard] / 2
    need = lat_obs + snap.width[hazard] / 2 + EGO_WIDTH / 2 + 0.9
    ramp = max(12.0, 2.2 * max(ego.v, 4.0))
    s0 = max(ego.s, s_obs - half_len - FRONT - ramp - 2.0)
    s1 = s0 + ramp
    s2 = s_obs + half_len + EGO_REAR_OVERHANG + 4.0
    s3 = s2 + ramp
    if s1 > s_obs - half_len - FRONT + 1.0:  # too close to swing out in time: wait behind it
        return None
    v_pass = max(ego.v, 5.0)
    t_pass = (s3 - ego.s) / v_pass + 3.0
    for k in range(len(snap.xy)):
        if k == hazard:
            continue
        s_k, lat_k = path.project(snap.xy[k : k + 1])
        s_k, lat_k = float(s_k[0]), float(lat_k[0])
        if not -1.0 < lat_k < need + BORROWED_REACH:  # neither in our lane nor the one we borrow
            continue
        tangent_yaw = np.interp(s_k, path.s, path.yaw)
        along = float(snap.vel[k] @ np.array([np.cos(tangent_yaw), np.sin(tangent_yaw)]))
        reach = s_k + along * t_pass  # where it will be when we are done
        lo, hi = min(s_k, reach), max(s_k, reach)
        if hi > ego.s - 8.0 and lo < s3 + 10.0 and lat_k > lat_obs + 0.5:
            return None  # oncoming traffic in the passing zone
        if lat_k <= lat_obs + 0.5 and s_obs + half_len < s_k < s3 + 8.0:
            return None  # something in our lane just past the hazard: nowhere to return
    return LateralPlan(s0, s1, s2, s3, need)


def turn_step(ego: Ego, road_map: RoadMap, t: float) -> None:
    """One step of the three-point turn: forward full left, reverse full right, repeat until the
    ego faces back down the road; each phase stops before the kerb with a margin."""
    x, y, yaw = ego.pose
    forward = ego.phase % 2 == 0
    steer = MAX_STEER if forward else -MAX_STEER
    target = TURN_SPEED if forward else -TURN_SPEED
    if ego.pause > 0:
        ego.pause -= DT
        ego.v, ego.accel = 0.0, 0.0
        return
    # look ahead by the stopping distance plus a margin: would the box leave the road?
    v_look = target if abs(ego.v) < 1e-3 else ego.v
    look = np.sign(v_look) * (v_look**2 / (2 * 1.5) + 0.6)
    yaw_l = yaw + look / EGO_WHEELBASE * np.tan(steer)
    xl, yl = x + look * np.cos((yaw + yaw_l) / 2), y + look * np.sin((yaw + yaw_l) / 2)
    corners = ego_corners(xl, yl, yaw_l)
    blocked = not road_map.drivable(corners, margin=-0.5).all()
    heading_done = forward and abs(wrap_angle(yaw - np.pi)) < np.deg2rad(12.0)
    if blocked or heading_done:
        a = -np.sign(ego.v) * min(1.5, abs(ego.v) / DT)
    else:
        a = np.clip((target - ego.v) / DT, -1.5, 1.0)
    v_new = ego.v + a * DT
    if blocked and np.sign(v_new) != np.sign(ego.v) or (blocked and abs(v_new) < 1e-3):
        v_new = 0.0
    ds = 0.5 * (ego.v + v_new) * DT
    yaw_new = yaw + ds / EGO_WHEELBASE * np.tan(steer)
    mid = (yaw + yaw_new) / 2
    ego.pose = (x + ds * np.cos(mid), y + ds * np.sin(mid), float(wrap_angle(yaw_new)))
    ego.accel, ego.v = (v_new - ego.v) / DT, v_new
    ego.mark("three_point_turn", t)
    if v_new == 0.0 and (blocked or heading_done):
        if heading_done:
            _hand_over(ego)
        else:
            ego.phase += 1
            ego.pause = 0.8
            if ego.phase > 8:
                raise RuntimeError("three-point turn did not converge")


def _hand_over(ego: Ego) -> None:
    """Back on a lane after the turn: follow the return route, easing any lateral error out."""
    route = ego.return_route
    s, lat = route.path.project(np.array([ego.pose[:2]]))
    ego.route, ego.s, ego.phase = route, float(s[0]), 99
    ego.v_cap = speed_cap(route, ego.idm.v0)
    ego.plan = LateralPlan(ego.s - 2.0, ego.s - 1.0, ego.s, ego.s + 14.0, float(lat[0]))


def free_future(path: Path, s: float, v: float, idm: Idm, v_cap: np.ndarray, steps: int) -> np.ndarray:
    """Where the ego would be over ``steps`` steps on an empty road: the counterfactual that
    decides whether a sample is perception-critical. Returns arc lengths [steps]."""
    out = np.empty(steps)
    for k in range(steps):
        cap = float(np.interp(s, path.s, v_cap))
        a = float(idm.accel(v, cap, np.inf, 0.0))
        v_new = max(0.0, v + a * DT)
        s += 0.5 * (v + v_new) * DT
        v = v_new
        out[k] = s
    return out


def route_step(ego: Ego, snap: Snapshot, gap_junction: float, t: float, hazards: list[int]) -> None:
    """One IDM step along the route, planning an overtake when a broken-down car blocks it."""
    path = ego.route.path
    gap, v_lead = leader(
        path,
        ego.s + FRONT,
        ego.s - EGO_REAR_OVERHANG,
        EGO_WIDTH,
        snap,
        exclude=len(snap.xy) - 1,
        lateral_at=ego.lateral if ego.plan else None,
    )
    if ego.plan is None and hazards and np.isfinite(gap) and gap < 30.0:
        for h in hazards:
            s_h, _ = path.project(snap.xy[h : h + 1])
            if abs(float(s_h[0]) - snap.length[h] / 2 - (ego.s + FRONT) - gap) < 1.0:
                ego.plan = plan_overtake(ego, snap, h, t)
                if ego.plan is not None:
                    gap, v_lead = leader(
                        path,
                        ego.s + FRONT,
                        ego.s - EGO_REAR_OVERHANG,
                        EGO_WIDTH,
                        snap,
                        exclude=len(snap.xy) - 1,
                        lateral_at=ego.lateral,
                    )
                break
    if ego.plan is not None and ego.phase != 99:
        if ego.s > ego.plan.s3:
            ego.plan = None
        elif ego.s >= ego.plan.s0:
            ego.mark("overtake", t)
    if gap_junction < gap:
        gap, v_lead = gap_junction, 0.0
    cap = float(np.interp(ego.s, path.s, ego.v_cap))
    a = float(ego.idm.accel(ego.v, cap, gap, ego.v - v_lead))
    v_new = max(0.0, ego.v + a * DT)
    ego.s += 0.5 * (ego.v + v_new) * DT
    ego.accel, ego.v = (v_new - ego.v) / DT, v_new
    ego.pose = ego.route_pose()
