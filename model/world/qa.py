"""Rule-based DriveLM-style question-answer pairs for one world sample (DiMA appendix A, Fig. 9-11).

The paper turns nuScenes labels into rule-derived attributes (camera, class, future movement,
future speed, direction, collision probability) and lets Llama-3 phrase QA pairs from them; the
behaviour QA is purely rule-based. Here every attribute is computed from the sample's arrays
by the rules below and ``qa_templates`` phrases them, so an answer is a function of the labels
alone and the generator's ``rng`` only picks templates, paraphrases and which objects to ask
about. This module holds the facts; ``qa_templates`` holds the wording.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from model.world import qa_templates as tpl
from model.world.camera import CAMERAS, CameraRig, project
from model.world.classes import AGENT_CLASSES, EGO_LENGTH, EGO_REAR_OVERHANG, EGO_WIDTH

CATEGORIES: tuple[str, ...] = ("perception", "prediction", "planning", "behavior")
REGIONS: tuple[str, ...] = ("front", "front left", "front right", "back", "back left", "back right")
REF_H, REF_W = 900, 1600  # DriveLM tags pixels at nuScenes' native resolution, whatever we render at

DT = 0.5  # s between future waypoints
MOVING_SPEED = 0.5  # m/s: below this an agent or the ego counts as standing still
STOP_DIST = 1.0  # m over the 3 s horizon: less than this is "not moving" (absorbs label noise)
SPEED_CHANGE = 1.5  # m/s between now and 3 s: smaller changes read as constant speed
LOOKAHEAD = 10.0  # m past the end of the ego path, so an agent the ego stops behind is "in its way"
CORRIDOR_MARGIN = 0.3  # m of clearance added to the half widths of the ego and the agent
BRAKE_DECEL = 4.0  # m/s^2, "steps on the brakes"
EGO_CENTRE = EGO_LENGTH / 2 - EGO_REAR_OVERHANG  # rear axle -> box centre, along x


def region_of(x: float, y: float) -> str:
    """Sector of the bearing, split half-way between neighbouring camera yaws (0, ±55, ±110, 180)."""
    deg = math.degrees(math.atan2(y, x))
    side = "left" if deg > 0 else "right"
    if abs(deg) <= 27.5:
        return "front"
    if abs(deg) <= 82.5:
        return f"front {side}"
    if abs(deg) <= 145.0:
        return f"back {side}"
    return "back"


@lru_cache(maxsize=1)
def _ref_ego2img() -> tuple[np.ndarray, ...]:
    # Built on first use, not at import: importing the QA module must stay free.
    return tuple(cam.ego2img for cam in CameraRig.build(REF_H, REF_W).cameras)


def agent_tags(sample: dict) -> dict[int, str]:
    """Row -> ``<c{row+1},{CAMERA},{u:.1f},{v:.1f}>`` for agents whose box centre some camera sees."""
    rows = np.flatnonzero(np.asarray(sample["agent_mask"], bool))
    if len(rows) == 0:
        return {}
    pts = np.asarray(sample["agent_boxes"], np.float64)[rows, :3]
    best_off = np.full(len(rows), np.inf)
    best_cam = np.full(len(rows), -1)
    best_uv = np.zeros((len(rows), 2))
    for ci, mat in enumerate(_ref_ego2img()):
        uv, depth = project(pts, mat)
        inside = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < REF_W) & (uv[:, 1] >= 0) & (uv[:, 1] < REF_H)
        # Overlapping views: the camera where the centre is nearest the image centre sees it best.
        off = np.hypot(uv[:, 0] - REF_W / 2, uv[:, 1] - REF_H / 2)
        better = inside & (off < best_off)
        best_off[better], best_cam[better], best_uv[better] = off[better], ci, uv[better]
    return {
        int(row): f"<c{row + 1},{CAMERAS[best_cam[i]]},{best_uv[i, 0]:.1f},{best_uv[i, 1]:.1f}>"
        for i, row in enumerate(rows)
        if best_cam[i] >= 0
    }


def _dedup(path: np.ndarray, eps: float = 0.05) -> np.ndarray:
    keep = [path[0]]
    for p in path[1:]:
        if np.hypot(*(p - keep[-1])) > eps:
            keep.append(p)
    return np.array(keep)


def _last_direction(path: np.ndarray) -> np.ndarray | None:
    seg = np.diff(path, axis=0)
    sig = seg[np.hypot(seg[:, 0], seg[:, 1]) > 0.1]
    return sig[-1] / np.hypot(*sig[-1]) if len(sig) else None


@dataclass(frozen=True)
class EgoMotion:
    speed: float  # m/s now, from ego_status
    end_speed: float  # m/s over the last future step
    path: np.ndarray  # [K, 2], origin first, then the valid future waypoints
    path_len: float
    reversing: bool
    steering: str
    speed_phrase: str


def _ego_motion(sample: dict) -> EgoMotion:
    v0 = float(sample["ego_status"][0])
    fut = np.asarray(sample["ego_future"], np.float64)[np.asarray(sample["ego_future_mask"], bool)]
    path = np.vstack([np.zeros((1, 2)), fut])
    seg = np.diff(path, axis=0)
    seg_len = np.hypot(seg[:, 0], seg[:, 1])
    length = float(seg_len.sum())
    end_speed = float(seg_len[-1] / DT) if len(seg_len) else v0
    mean_speed = length / (DT * len(seg_len)) if len(seg_len) else v0
    moved = seg[seg_len > 0.1]
    # Backwards if the first real move goes against the heading, or the path ends behind the axle.
    reversing = bool((len(moved) and moved[0, 0] < 0) or (len(fut) and fut[-1, 0] < -0.5))
    steering = "going straight"
    if length >= STOP_DIST:
        p = path * np.array([-1.0, 1.0]) if reversing else path  # judge a reverse by where it heads
        d = _last_direction(p)
        h = math.degrees(math.atan2(d[1], d[0])) if d is not None else 0.0
        lat = float(p[-1, 1])
        side = "left" if (h if abs(h) >= 8 else lat) > 0 else "right"
        if abs(h) >= 30:
            steering = f"turning {side}"
        elif abs(h) >= 8 or abs(lat) >= 1.0:
            steering = f"slightly steering to the {side}"
    if reversing:
        speed_phrase = "reversing"
    elif v0 < MOVING_SPEED and length < STOP_DIST:
        speed_phrase = "not moving"
    elif end_speed - v0 > SPEED_CHANGE:
        speed_phrase = "accelerating"
    elif v0 - end_speed > SPEED_CHANGE:
        speed_phrase = "decelerating"
    elif mean_speed >= 10.0:
        speed_phrase = "driving fast"
    elif mean_speed >= 5.0:
        speed_phrase = "driving at a moderate speed"
    else:
        speed_phrase = "driving slowly"
    return EgoMotion(v0, end_speed, path, length, reversing, steering, speed_phrase)


def ego_behavior(sample: dict) -> tuple[str, str]:
    """(steering, speed) phrases of the ego over its future, e.g. ("turning left", "decelerating")."""
    m = _ego_motion(sample)
    return m.steering, m.speed_phrase


@dataclass(frozen=True)
class AgentMotion:
    traj: np.ndarray  # [7, 2] positions at t = 0, 0.5, ..., 3.0 s (gaps filled at constant velocity)
    speed: float  # m/s now
    moving: bool  # now
    stopped: bool  # over the whole horizon
    movement: str  # future verb phrase: "remain stopped", "go straight", "turn left", ...
    trend: str  # "not move", "keep a constant speed", "speed up", "slow down", "come to a stop", ...
    direction: str  # "toward", "away from" or "alongside" the ego's current position


def _agent_motion(sample: dict, row: int) -> AgentMotion:
    box = np.asarray(sample["agent_boxes"], np.float64)[row]
    vel = np.asarray(sample["agent_vel"], np.float64)[row]
    fut = np.asarray(sample["agent_future"], np.float64)[row]
    mask = np.asarray(sample["agent_future_mask"], bool)[row]
    pts = [box[:2]]
    for k in range(len(fut)):
        pts.append(fut[k] if mask[k] else pts[-1] + vel * DT)
    traj = np.array(pts)
    speed = float(np.hypot(*vel))
    disp = float(np.hypot(*(traj[-1] - traj[0])))
    end_speed = float(np.hypot(*(traj[-1] - traj[-2])) / DT)
    stopped = speed < MOVING_SPEED and disp < STOP_DIST
    d0, d1 = float(np.hypot(*traj[0])), float(np.hypot(*traj[-1]))
    direction = "toward" if d1 < d0 - 1.0 else "away from" if d1 > d0 + 1.0 else "alongside"
    if stopped:
        return AgentMotion(traj, speed, False, True, "remain stopped", "not move", direction)
    seg = np.diff(traj, axis=0)
    first = seg[np.hypot(seg[:, 0], seg[:, 1]) > 0.1]
    if speed >= MOVING_SPEED:
        h0 = math.atan2(vel[1], vel[0])
    else:  # starting from rest: its first real step, else the box heading
        h0 = math.atan2(first[0, 1], first[0, 0]) if len(first) else float(box[6])
    d = _last_direction(traj)
    turn = (
        0.0 if d is None else math.degrees((math.atan2(d[1], d[0]) - h0 + math.pi) % (2 * math.pi) - math.pi)
    )
    side = "left" if turn > 0 else "right"
    if abs(turn) >= 30:
        movement = f"turn {side}"
    elif abs(turn) >= 10:
        movement = f"slightly steer to the {side}"
    else:
        movement = "go straight"
    change = max(SPEED_CHANGE, 0.2 * speed)
    if speed < MOVING_SPEED:
        trend = "start moving"
    elif end_speed < MOVING_SPEED:
        trend = "come to a stop"
    elif end_speed - speed > change:
        trend = "speed up"
    elif speed - end_speed > change:
        trend = "slow down"
    else:
        trend = "keep a constant speed"
    return AgentMotion(traj, speed, speed >= MOVING_SPEED, False, movement, trend, direction)


def _half_extents(box: np.ndarray, heading: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Half extents of the box along and across ``heading`` (the frame we compare in)."""
    rel = box[6] - heading
    c, s = np.abs(np.cos(rel)), np.abs(np.sin(rel))
    return c * box[3] / 2 + s * box[4] / 2, s * box[3] / 2 + c * box[4] / 2


def _collision_time(box: np.ndarray, traj: np.ndarray, ego_x: np.ndarray, t: np.ndarray) -> float | None:
    """First time the ego box (centre at ``ego_x`` on y = 0, current heading) overlaps the agent."""
    times = np.arange(len(traj)) * DT
    ax, ay = np.interp(t, times, traj[:, 0]), np.interp(t, times, traj[:, 1])
    hx, hy = _half_extents(box, 0.0)
    hit = (np.abs(ax - ego_x) < EGO_LENGTH / 2 + hx) & (np.abs(ay) < EGO_WIDTH / 2 + hy)
    return float(t[np.argmax(hit)]) if hit.any() else None


def _risk(t_hit: float | None) -> str:
    return "low" if t_hit is None else "high" if t_hit <= 1.5 else "medium"


def _to_polyline(pts: np.ndarray, line: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc length s, lateral distance and segment heading of each point's nearest spot on ``line``."""
    a, ab = line[:-1], np.diff(line, axis=0)
    seg_len = np.hypot(ab[:, 0], ab[:, 1])
    rel = pts[:, None, :] - a[None]
    u = np.clip((rel * ab[None]).sum(-1) / seg_len**2, 0.0, 1.0)
    dist = np.hypot(*(rel - u[..., None] * ab[None]).transpose(2, 0, 1))
    j = dist.argmin(1)
    idx = np.arange(len(pts))
    s = np.concatenate([[0.0], np.cumsum(seg_len)])[j] + u[idx, j] * seg_len[j]
    return s, dist[idx, j], np.arctan2(ab[j, 1], ab[j, 0])


def _segments_cross(p: np.ndarray, q: np.ndarray) -> bool:
    """Whether polylines p and q properly intersect (collinear overlap, i.e. following, does not count)."""
    p0, p1, q0, q1 = p[:-1, None], p[1:, None], q[None, :-1], q[None, 1:]

    def cross(o, a, b):
        return (a[..., 0] - o[..., 0]) * (b[..., 1] - o[..., 1]) - (a[..., 1] - o[..., 1]) * (
            b[..., 0] - o[..., 0]
        )

    return bool(
        ((cross(q0, q1, p0) * cross(q0, q1, p1) < 0) & (cross(p0, p1, q0) * cross(p0, p1, q1) < 0)).any()
    )


@dataclass
class Scene:
    """Every rule-derived fact the templates may state about one sample (per-agent dicts keyed by row)."""

    rows: list[int]  # real agents (agent_mask True), nearest first
    tags: dict[int, str]
    ego: EgoMotion
    command: int
    sample_tags: tuple[str, ...]
    layout: str
    cls: dict[int, str] = field(default_factory=dict)
    xy: dict[int, tuple[float, float]] = field(default_factory=dict)
    dist: dict[int, float] = field(default_factory=dict)
    region: dict[int, str] = field(default_factory=dict)
    motion: dict[int, AgentMotion] = field(default_factory=dict)
    crosses: dict[int, bool] = field(default_factory=dict)  # crosses the ego corridor's centre line
    risk_keep: dict[int, str] = field(
        default_factory=dict
    )  # collision probability if the ego keeps its speed
    risk_brake: dict[int, str] = field(default_factory=dict)  # ... if it brakes at BRAKE_DECEL
    # (s along the ego path, row, "stationary" | "ahead" | "crossing"), nearest first
    corridor: list[tuple[float, int, str]] = field(default_factory=list)

    def ref(self, row: int) -> str:
        """The agent's tag, or a description when no camera sees its centre."""
        return (
            self.tags.get(row)
            or f"the {self.cls[row]} about {self.dist[row]:.0f} m to the {self.region[row]}"
        )

    def pick_tagged(self, rng: np.random.Generator) -> int | None:
        cands = [r for r in self.rows if r in self.tags]
        if not cands:
            return None
        w = np.array([1.0 / (self.dist[r] + 5.0) for r in cands])  # ask about near objects more often
        return int(cands[rng.choice(len(cands), p=w / w.sum())])


def build_scene(sample: dict) -> Scene:
    boxes = np.asarray(sample["agent_boxes"], np.float64)
    valid = np.flatnonzero(np.asarray(sample["agent_mask"], bool))
    rows = sorted((int(r) for r in valid), key=lambda r: (float(np.hypot(*boxes[r, :2])), r))
    ego = _ego_motion(sample)
    # The corridor: the planned path plus a look-ahead along its last heading (straight ahead if still).
    path = _dedup(ego.path)
    d = _last_direction(path) if len(path) > 1 else None
    path = np.vstack([path, path[-1] + (np.array([1.0, 0.0]) if d is None else d) * LOOKAHEAD])
    t = np.arange(1, 31) * 0.1  # 0.1 s steps: at 0.5 s a fast ego could jump over a crossing agent
    keep_x = ego.speed * t + EGO_CENTRE
    t_stop = ego.speed / BRAKE_DECEL
    brake_x = (
        np.where(t < t_stop, ego.speed * t - BRAKE_DECEL * t**2 / 2, ego.speed * t_stop / 2) + EGO_CENTRE
    )
    sc = Scene(
        rows=rows,
        tags=agent_tags(sample),
        ego=ego,
        command=int(sample["command"]),
        sample_tags=tuple(sample.get("tags", ())),
        layout=str(sample.get("layout", "")),
    )
    times = np.arange(7) * DT
    for r in rows:
        box, m = boxes[r], _agent_motion(sample, r)
        x, y = float(box[0]), float(box[1])
        sc.cls[r], sc.xy[r], sc.dist[r] = AGENT_CLASSES[int(sample["agent_cls"][r])], (x, y), math.hypot(x, y)
        sc.region[r], sc.motion[r] = region_of(x, y), m
        own = _dedup(m.traj)
        sc.crosses[r] = len(own) > 1 and _segments_cross(own, path)
        sc.risk_keep[r] = _risk(_collision_time(box, m.traj, keep_x, t))
        sc.risk_brake[r] = _risk(_collision_time(box, m.traj, brake_x, t))
        dense = np.stack([np.interp(t, times, m.traj[:, i]) for i in range(2)], 1)
        pts = np.vstack([m.traj[:1], dense])
        s, lat, head = _to_polyline(pts, path)
        _, across = _half_extents(box, head)
        inside = (lat < EGO_WIDTH / 2 + across + CORRIDOR_MARGIN) & (s > 0.5)
        if inside.any():
            kind = "crossing" if not inside[0] else "stationary" if m.stopped else "ahead"
            sc.corridor.append((float(s[inside].min()), r, kind))
    sc.corridor.sort()
    return sc


def make_qa(sample: dict, rng: np.random.Generator) -> list[dict]:
    """About 2-4 QA pairs per category; each ``{"category", "template", "question", "answer"}``
    (``template``: the generator's name, so evaluation can tell closed answers from open ones).

    Each category's first template is DriveLM's canonical question (objects in a region, what to
    notice first, safe actions, ego behaviour) and is always asked, so every sample trains them;
    the rest are drawn by ``rng`` and skipped when they do not apply (e.g. nothing is tagged).
    """
    scene = build_scene(sample)
    out: list[dict] = []
    for cat in CATEGORIES:
        gens = tpl.GENERATORS[cat]
        want = int(rng.integers(2, 5))
        order = [0, *(1 + rng.permutation(len(gens) - 1))]
        n = 0
        for i in order:
            if n >= want:
                break
            gen = gens[int(i)]
            qa = gen(scene, rng)
            if qa is not None:
                out.append({"category": cat, "template": gen.__name__, "question": qa[0], "answer": qa[1]})
                n += 1
    return out
