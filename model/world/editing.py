"""Scene editing (DiMA §3.4, the third surrogate task): add or remove one agent in a frame's
labels, with the ego plan and a question-answer pair that the edited labels imply, by rules.

- **Add**: a stopped car placed on the expert's own path ahead, aligned with it; the edited plan
  follows the same path but never passes a point ``STOP_GAP`` short of the car's rear.
- **Remove**: an agent away from the expert's path (every future waypoint at least
  ``CLEAR_OF_PATH`` from it), so the rule keeps the expert's plan as it is; the QA counts that
  class near the ego in the edited scene.

Numpy only; positions in the current ego frame (x forward, y left, rear axle at the origin).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.world.classes import AGENT_CLASSES, CAR, EGO_LENGTH, EGO_REAR_OVERHANG

ADD, REMOVE = 0, 1
MIN_AHEAD, MAX_AHEAD = 8.0, 30.0  # m along the path where an added car may stand
STOP_GAP = 2.0  # m left between the ego's front bumper and the added car's rear
CLEAR_OF_PATH = 4.0  # m: a removed agent this far from every planned waypoint cannot change the plan
COUNT_RADIUS = 30.0  # m, the removal QA counts agents of the class within this of the ego
CAR_SIZE = (4.4, 1.85)  # m, length and width of an added car
FRONT = EGO_LENGTH - EGO_REAR_OVERHANG  # m, rear axle to the ego's front bumper


@dataclass(frozen=True)
class Edit:
    """One edit of a frame: what changed, the ego plan and the QA the edited labels imply.

    kind: ADD or REMOVE; agent: the removed agent's row (REMOVE), else -1; box: the added car as
    (x, y, z, length, width, height, yaw) (ADD), else the removed agent's box; cls: its class;
    ego_future [6, 2]: the plan in the edited scene; question, answer: the QA on the edit.
    """

    kind: int
    agent: int
    box: np.ndarray
    cls: int
    ego_future: np.ndarray
    question: str
    answer: str


def arc_lengths(path: np.ndarray) -> np.ndarray:
    """Distance travelled from the origin at each waypoint: path [T, 2] -> [T]."""
    steps = np.diff(np.concatenate([np.zeros((1, 2)), path]), axis=0)
    return np.cumsum(np.hypot(steps[:, 0], steps[:, 1]))


def point_at(path: np.ndarray, s: float) -> tuple[np.ndarray, float]:
    """The point at arc length ``s`` along the polyline origin -> path [T, 2], extended straight
    past its end along its last real step (one of at least 5 cm), and the heading there."""
    pts = np.concatenate([np.zeros((1, 2)), path])
    arc = np.concatenate([[0.0], arc_lengths(path)])
    segs = np.diff(pts, axis=0)
    lengths = np.hypot(segs[:, 0], segs[:, 1])
    moving = np.flatnonzero(lengths >= 0.05)
    if not len(moving):  # at rest: straight ahead
        return np.array([s, 0.0]), 0.0
    if s >= arc[-1]:
        d = segs[moving[-1]] / lengths[moving[-1]]
        return pts[-1] + (s - arc[-1]) * d, float(np.arctan2(d[1], d[0]))
    # the moving step that reaches s (the last one when only steps under 5 cm come after it)
    k = moving[min(int(np.searchsorted(arc[moving + 1], s)), len(moving) - 1)]
    frac = np.clip((s - arc[k]) / lengths[k], 0.0, 1.0)
    return pts[k] + frac * segs[k], float(np.arctan2(segs[k][1], segs[k][0]))


def stop_short(path: np.ndarray, stop_s: float) -> np.ndarray:
    """The same path with every waypoint held at arc length ``stop_s`` at most: [T, 2] -> [T, 2]."""
    arc = arc_lengths(path)
    return np.stack([path[t] if arc[t] <= stop_s else point_at(path, stop_s)[0] for t in range(len(path))])


def add_car(labels: dict, rng: np.random.Generator) -> Edit | None:
    """A stopped car on the expert's path; None when the expert does not drive far enough ahead
    (at rest, or turning on the spot) for a car to stand in its way."""
    path = np.asarray(labels["ego_future"], np.float64)
    if not np.asarray(labels["ego_future_mask"], bool).all():
        return None
    travel = arc_lengths(path)[-1]
    far = min(MAX_AHEAD, travel + FRONT + CAR_SIZE[0])  # the car must stand where the ego would reach
    if far <= MIN_AHEAD:
        return None
    centre_s = float(rng.uniform(MIN_AHEAD, far))
    (x, y), yaw = point_at(path, centre_s)
    stop_s = max(0.0, centre_s - CAR_SIZE[0] / 2 - STOP_GAP - FRONT)
    plan = stop_short(path, stop_s)
    box = np.array([x, y, 0.8, CAR_SIZE[0], CAR_SIZE[1], 1.5, yaw], np.float32)
    gap = centre_s - CAR_SIZE[0] / 2 - FRONT
    question = "Is a stopped vehicle blocking the ego vehicle's path?"
    answer = f"Yes, a stopped car about {gap:.0f} m ahead. The ego vehicle stops behind it."
    return Edit(ADD, -1, box, CAR, plan.astype(np.float32), question, answer)


def remove_agent(labels: dict, rng: np.random.Generator) -> Edit | None:
    """An agent clear of the expert's path, removed; None when no agent is clear of it."""
    mask = np.asarray(labels["agent_mask"], bool)
    boxes, classes = np.asarray(labels["agent_boxes"]), np.asarray(labels["agent_cls"])
    path = np.concatenate([np.zeros((1, 2)), np.asarray(labels["ego_future"], np.float64)])
    near = np.linalg.norm(boxes[:, None, :2] - path[None], axis=-1).min(-1)  # [A]
    clear = np.flatnonzero(mask & (near >= CLEAR_OF_PATH))
    if not len(clear):
        return None
    a = int(rng.choice(clear))
    cls = int(classes[a])
    dist = np.hypot(boxes[:, 0], boxes[:, 1])
    left = int((mask & (classes == cls) & (dist <= COUNT_RADIUS)).sum() - (dist[a] <= COUNT_RADIUS))
    name = AGENT_CLASSES[cls]
    question = f"How many agents of class {name} are within {COUNT_RADIUS:.0f} m of the ego vehicle?"
    answer = f"{left}."
    plan = np.asarray(labels["ego_future"], np.float32).copy()
    return Edit(REMOVE, a, boxes[a].astype(np.float32), cls, plan, question, answer)


def edit_scene(labels: dict, rng: np.random.Generator) -> Edit | None:
    """Add or remove, each half the time; the other kind when the first does not apply."""
    first, second = (add_car, remove_agent) if rng.random() < 0.5 else (remove_agent, add_car)
    return first(labels, rng) or second(labels, rng)
