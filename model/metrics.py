"""Open-loop planning metrics of DESIGN §5 (numpy only): L2 error and collision rate under the
two protocols of the paper, the constant-velocity baseline and a markdown table of results.

Trajectories are 6 waypoints at t = 0.5 .. 3.0 s, absolute (x, y) in the current ego frame
(x forward, y left, metres, origin at the rear axle). A frame whose ground-truth future is not
fully valid is left out of every metric and reported as ``invalid_frames``.

Protocols (``protocol`` argument):
- ``"vad"`` (VAD / ST-P3 evaluation): the value at T s is the mean over the first 2T steps, so
  3 s is the mean over all six. The paper's Table 1 "Ave" under this protocol is the mean of the
  1/2/3 s values, ``*_avg`` here; ``*_all`` equals ``*_3s``, so its table leaves it out.
- ``"standard"`` (PARA-Drive's standardized evaluation): the value at the waypoint itself (step
  2T), ``*_avg`` = Ave_{1,2,3s} (mean of the three) and ``*_all`` = Ave_all (mean of all six).

Collisions (``collision`` argument), named apart since they differ by about a factor of two:
- ``"exact"``, the project's own (``ego_collisions``): the ego box turned along the trajectory,
  placed from the rear axle, against every agent class, barriers included;
- ``"vad"``, VAD's (``model.vad_collision``): an unturned ego footprint on a 0.5 m raster of the
  vehicles and pedestrians. The VAD-protocol table uses it, the standardized one the exact one.
"""

from __future__ import annotations

from typing import Literal

import numpy as np

from model.vad_collision import vad_collisions
from model.world.classes import EGO_LENGTH, EGO_WIDTH
from model.world.geometry import box_corners, ego_corners, polygons_overlap

Protocol = Literal["vad", "standard"]
PROTOCOLS: tuple[str, ...] = ("vad", "standard")
Collision = Literal["exact", "vad"]
COLLISIONS: tuple[str, ...] = ("exact", "vad")
PROTOCOL_COLLISION = {"vad": "vad", "standard": "exact"}  # the collision each protocol's table uses
COLLISION_NAMES = {"exact": "exact collision", "vad": "VAD collision"}
DT = 0.5  # s between waypoints
STEPS = 6
HORIZONS = (1, 2, 3)  # s
MIN_STEP = 0.05  # m; a shorter displacement gives no usable heading, so the previous one is kept


def _check_protocol(protocol: str) -> None:
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be one of {PROTOCOLS}, got {protocol!r}")


def valid_frames(gt_mask: np.ndarray) -> np.ndarray:
    """Frames whose future is fully valid: gt_mask bool [N, 6] -> bool [N]."""
    return np.asarray(gt_mask, dtype=bool).all(axis=-1)


def l2_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Per-waypoint displacement error (m): pred [N, 6, 2], gt [N, 6, 2] -> [N, 6]."""
    return np.linalg.norm(np.asarray(pred, np.float64) - np.asarray(gt, np.float64), axis=-1)


def summarise(values: np.ndarray, weight: np.ndarray, protocol: Protocol) -> dict[str, float]:
    """Per-step values [N, 6] averaged over the (frame, step) pairs where weight [N, 6] is True.

    Returns {"1s", "2s", "3s", "avg", "all"}; NaN where nothing is left to average. Pooling over
    (frame, step) pairs equals the per-frame mean then the frame mean when no step is excluded.
    """
    _check_protocol(protocol)
    w = np.asarray(weight, dtype=bool)
    v = np.where(w, values, 0.0)

    def mean(steps: slice) -> float:
        n = int(w[:, steps].sum())
        return float(v[:, steps].sum() / n) if n else float("nan")

    out = {}
    for t in HORIZONS:
        out[f"{t}s"] = mean(slice(0, 2 * t) if protocol == "vad" else slice(2 * t - 1, 2 * t))
    out["avg"] = float(np.mean([out[f"{t}s"] for t in HORIZONS]))
    out["all"] = mean(slice(0, STEPS))
    return out


def l2_metrics(pred: np.ndarray, gt: np.ndarray, gt_mask: np.ndarray, protocol: Protocol) -> dict:
    """L2 (m) under ``protocol``: pred, gt [N, 6, 2], gt_mask bool [N, 6].

    Returns {"L2_1s", "L2_2s", "L2_3s", "L2_avg", "L2_all", "frames", "invalid_frames"}.
    """
    valid = valid_frames(gt_mask)
    s = summarise(l2_errors(pred, gt), np.repeat(valid[:, None], STEPS, axis=1), protocol)
    out = {f"L2_{k}": val for k, val in s.items()}
    return out | {"frames": int(valid.sum()), "invalid_frames": int((~valid).sum())}


def headings(traj: np.ndarray, start: np.ndarray | None = None, yaw0=0.0) -> np.ndarray:
    """Heading along a trajectory: traj [..., T, 2] -> yaw [..., T] (rad).

    Step t's heading is that of the displacement from point t-1 (``start`` [..., 2] before the
    first, default the origin); a step shorter than MIN_STEP keeps the previous heading, starting
    from ``yaw0`` (broadcastable to [...]), so a trajectory at rest keeps yaw0.
    """
    traj = np.asarray(traj, np.float64)
    first = np.zeros_like(traj[..., :1, :]) if start is None else np.asarray(start, np.float64)[..., None, :]
    d = np.diff(np.concatenate([first, traj], axis=-2), axis=-2)  # [..., T, 2]
    yaw = np.broadcast_to(np.asarray(yaw0, np.float64), traj.shape[:-2]).copy()
    out = np.empty(traj.shape[:-1])
    for t in range(traj.shape[-2]):
        moved = np.hypot(d[..., t, 0], d[..., t, 1]) >= MIN_STEP
        yaw = np.where(moved, np.arctan2(d[..., t, 1], d[..., t, 0]), yaw)
        out[..., t] = yaw
    return out


def ego_collisions(
    traj: np.ndarray, agent_boxes_future: np.ndarray, agent_future_mask: np.ndarray
) -> np.ndarray:
    """The project's exact collision: whether the ego box at each waypoint overlaps any agent box
    (of any class, barriers included) at that time.

    traj [N, 6, 2]; agent_boxes_future [N, A, 6, 5] as (x, y, length, width, yaw) of the box
    centre; agent_future_mask bool [N, A, 6] -> bool [N, 6]. The ego box (4.084 x 1.85 m, centre
    1.142 m ahead of the rear axle) is oriented by ``headings``; touching is no overlap.
    """
    traj = np.asarray(traj, np.float64)
    boxes = np.nan_to_num(np.asarray(agent_boxes_future, np.float64))  # masked slots may hold NaN
    ego = ego_corners(traj[..., 0], traj[..., 1], headings(traj))  # [N, 6, 4, 2]
    # Only pairs whose circumscribed circles meet can overlap: run the SAT test on those alone.
    gap = np.linalg.norm(ego.mean(-2)[:, None] - boxes[..., :2], axis=-1)  # [N, A, 6]
    reach = np.hypot(EGO_LENGTH, EGO_WIDTH) / 2 + np.hypot(boxes[..., 2], boxes[..., 3]) / 2
    n, a, t = np.nonzero(np.asarray(agent_future_mask, dtype=bool) & (gap < reach))
    b = boxes[n, a, t]  # [P, 5]
    hit = polygons_overlap(ego[n, t], box_corners(b[:, 0], b[:, 1], b[:, 2], b[:, 3], b[:, 4]))
    out = np.zeros(traj.shape[:2], dtype=bool)
    out[n[hit], t[hit]] = True
    return out


def step_collisions(
    traj: np.ndarray,
    agent_boxes_future: np.ndarray,
    agent_future_mask: np.ndarray,
    agent_cls: np.ndarray | None = None,
    collision: Collision = "exact",
) -> np.ndarray:
    """``ego_collisions`` or ``vad_collisions`` by name -> bool [N, 6]; agent_cls int [N, A] is
    needed by VAD's, which counts vehicles and pedestrians only."""
    if collision == "exact":
        return ego_collisions(traj, agent_boxes_future, agent_future_mask)
    if collision != "vad":
        raise ValueError(f"collision must be one of {COLLISIONS}, got {collision!r}")
    if agent_cls is None:
        raise ValueError("VAD's collision needs agent_cls")
    return vad_collisions(traj, agent_boxes_future, agent_future_mask, agent_cls)


def collision_rates(hit: np.ndarray, counted: np.ndarray, protocol: Protocol) -> dict:
    """Collision rate (%) from per-step hits bool [N, 6] over the counted steps bool [N, 6]:
    {"col_1s", "col_2s", "col_3s", "col_avg", "col_all"}."""
    s = summarise(np.asarray(hit, np.float64) * 100.0, counted, protocol)
    return {f"col_{k}": val for k, val in s.items()}


def collision_metrics(
    pred: np.ndarray,
    gt: np.ndarray,
    gt_mask: np.ndarray,
    agent_boxes_future: np.ndarray,
    agent_future_mask: np.ndarray,
    protocol: Protocol,
    collision: Collision = "exact",
    agent_cls: np.ndarray | None = None,
) -> dict:
    """Collision rate (%) under ``protocol`` and ``collision``; shapes as ``step_collisions``,
    gt_mask bool [N, 6].

    A (frame, step) where the ground-truth trajectory itself collides (by the same definition) is
    left out of numerator and denominator (the annotation, not the planner, is at fault there) and
    counted in "gt_collision_steps" (valid frames only). Returns {"col_1s", "col_2s", "col_3s",
    "col_avg", "col_all", "gt_collision_steps", "collision"}.
    """
    valid = valid_frames(gt_mask)
    hit = step_collisions(pred, agent_boxes_future, agent_future_mask, agent_cls, collision)
    gt_hit = step_collisions(gt, agent_boxes_future, agent_future_mask, agent_cls, collision) & valid[:, None]
    out = collision_rates(hit, valid[:, None] & ~gt_hit, protocol)
    return out | {"gt_collision_steps": int(gt_hit.sum()), "collision": collision}


def planning_metrics(
    pred: np.ndarray,
    gt: np.ndarray,
    gt_mask: np.ndarray,
    agent_boxes_future: np.ndarray,
    agent_future_mask: np.ndarray,
    protocol: Protocol,
    agent_cls: np.ndarray | None = None,
) -> dict:
    """``l2_metrics`` and ``collision_metrics`` (with the protocol's own collision) in one dict,
    plus "protocol"; one row of a table. agent_cls [N, A] is needed under the VAD protocol."""
    out = l2_metrics(pred, gt, gt_mask, protocol)
    out |= collision_metrics(pred, gt, gt_mask, agent_boxes_future, agent_future_mask, protocol,
                             PROTOCOL_COLLISION[protocol], agent_cls)  # fmt: skip
    return out | {"protocol": protocol}


def agent_boxes_future(agent_boxes: np.ndarray, agent_future: np.ndarray) -> np.ndarray:
    """Future agent boxes from the dataset labels, which store future centres but not yaw.

    agent_boxes [N, A, 7] (x, y, z, length, width, height, yaw), agent_future [N, A, 6, 2] ->
    [N, A, 6, 5] (x, y, length, width, yaw); yaw follows the motion, the current yaw at rest
    (an agent box is centred, so a reversing agent's flipped heading covers the same area).
    """
    boxes = np.asarray(agent_boxes, np.float64)
    fut = np.asarray(agent_future, np.float64)
    yaw = headings(fut, start=boxes[..., :2], yaw0=boxes[..., 6])
    size = np.broadcast_to(boxes[..., None, 3:5], (*fut.shape[:-1], 2))
    return np.concatenate([fut, size, yaw[..., None]], axis=-1)


def constant_velocity(ego_history: np.ndarray, ego_status: np.ndarray) -> np.ndarray:
    """Constant-velocity baseline: ego_history [N, 4, 2] (t = -2.0 .. -0.5 s), ego_status [N, 3]
    (signed speed, acceleration, yaw rate) -> trajectory [N, 6, 2].

    The velocity is the displacement from t = -0.5 s to the origin over 0.5 s; where that is
    shorter than MIN_STEP (at rest or starting) the status speed along +x is used instead.
    """
    d = -np.asarray(ego_history, np.float64)[:, -1]  # origin minus the position at -0.5 s
    speed = np.asarray(ego_status, np.float64)[:, 0]
    vel = np.where(
        (np.hypot(d[:, 0], d[:, 1]) < MIN_STEP)[:, None],
        np.stack([speed, np.zeros_like(speed)], axis=-1),
        d / DT,
    )
    t = DT * np.arange(1, STEPS + 1)
    return vel[:, None, :] * t[None, :, None]


_L2_COLUMNS = {
    "vad": (("L2 1s (m)", "L2_1s"), ("L2 2s (m)", "L2_2s"), ("L2 3s (m)", "L2_3s"), ("L2 Ave", "L2_avg")),
    "standard": (("L2 1s (m)", "L2_1s"), ("L2 2s (m)", "L2_2s"), ("L2 3s (m)", "L2_3s"),
                 ("L2 Ave_{1,2,3s}", "L2_avg"), ("L2 Ave_all", "L2_all")),
}  # fmt: skip
_PROTOCOL_NAMES = {"vad": "VAD evaluation", "standard": "standardized"}


def columns(protocol: Protocol) -> tuple[tuple[str, str], ...]:
    """(header, key) of a table's metric columns. The VAD protocol has no Ave_all: there it would
    be the 3 s value again (a cumulative mean over all six steps); its "Ave" is the mean of the
    1/2/3 s values, as the paper's Table 1."""
    l2 = _L2_COLUMNS[protocol]
    return l2 + tuple(("Col." + h[2:].replace(" (m)", " (%)"), "col" + k[2:]) for h, k in l2)


def metric_table(results: dict[str, dict], protocol: Protocol) -> str:
    """Markdown table, one row per method: results maps a method name to its ``planning_metrics``
    dict. Raises if a row was computed under another protocol, since the columns would mislead;
    a row whose collision is not the protocol's own (reports from before VAD's collision, which
    hold no "collision" and used the exact one) shows n/a for it."""
    _check_protocol(protocol)
    cols, collision = columns(protocol), PROTOCOL_COLLISION[protocol]
    head = f"| Method ({_PROTOCOL_NAMES[protocol]}, {COLLISION_NAMES[collision]}) | "
    lines = [head + " | ".join(c for c, _ in cols) + " | Frames |", "|---" + "|---:" * (len(cols) + 1) + "|"]
    for name, r in results.items():
        if r.get("protocol", protocol) != protocol:
            raise ValueError(f"{name}: computed under {r['protocol']!r}, table is {protocol!r}")
        same = r.get("collision", "exact") == collision
        vals = [r.get(k, float("nan")) if same or not k.startswith("col") else float("nan") for _, k in cols]
        cells = ["n/a" if v is None or np.isnan(v) else f"{v:.2f}" for v in vals]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {r.get('frames', 'n/a')} |")
    return "\n".join(lines) + "\n"
