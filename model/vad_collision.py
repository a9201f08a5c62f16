"""VAD's collision definition (its ``PlanningMetric``, from ST-P3), numpy only, for the
VAD-protocol table: what the paper's numbers were measured with, so that ours compare.

Beside the project's exact collision (``model.metrics.ego_collisions``) it differs in three ways:
- a BEV occupancy raster, 0.5 m cells over -50..50 m in x and y, of the ground-truth agents at
  each future step, holding vehicles and pedestrians only (not barriers); an agent box is filled,
  rotated, as the cells whose centres lie inside it;
- the ego footprint is NOT turned along the trajectory: a 4.084 x 1.85 m rectangle aligned with
  the current ego frame, its centre 0.5 m ahead of the waypoint (x in [wx - L/2 + 0.5,
  wx + L/2 + 0.5], y in [wy - W/2, wy + W/2]), rasterised to the cells whose centres lie inside it
  (as ``skimage.draw.polygon`` does); the exact box starts 0.9 m behind the rear axle instead;
- a step collides when any ego cell is occupied, so overlaps thinner than a cell can be missed.

This follows the definition, not every quirk of VAD's code (its agent fill rounds corners to
cells with ``cv2.fillPoly``; its ego cells off the grid are clamped onto the border, here they are
dropped: nothing off the grid is occupied). Cells on a box edge count as inside.

The raster is never built: a step collides exactly when some ego cell centre lies inside some
agent box of the step, so only the (at most 9 x 4) ego cells of each step are tested against the
agents near it.
"""

from __future__ import annotations

import numpy as np

from model.world.classes import BUS, CAR, CYCLIST, EGO_LENGTH, EGO_WIDTH, PEDESTRIAN, TRUCK

VAD_CLASSES = (CAR, TRUCK, BUS, PEDESTRIAN, CYCLIST)  # nuScenes' vehicle.* and human.*: no barrier
CELL = 0.5  # m
BOUND = 50.0  # m; the grid spans -BOUND .. BOUND in x and y
CELLS = int(2 * BOUND / CELL)  # 200 per axis
EGO_AHEAD = 0.5  # m, the ego footprint's centre ahead of the waypoint
# Most cell centres a closed interval of the ego's length / width can hold.
MAX_X, MAX_Y = int(EGO_LENGTH / CELL) + 1, int(EGO_WIDTH / CELL) + 1
EPS = 1e-9  # m; a centre on an edge counts as inside, despite rounding


def cell_centres() -> np.ndarray:
    """Cell centre coordinates along one axis [CELLS]: -49.75 .. 49.75 m."""
    return -BOUND + CELL / 2 + CELL * np.arange(CELLS)


def _axis_cells(lo: np.ndarray, hi: np.ndarray, most: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres of the cells whose centre lies in [lo, hi]: lo, hi [...] -> centres [..., most]
    and a mask [..., most] of those that exist (inside the interval and on the grid)."""
    first = np.ceil((lo - (-BOUND + CELL / 2)) / CELL - EPS)  # index of the first centre >= lo
    k = first[..., None] + np.arange(most)  # [..., most]
    centre = -BOUND + CELL / 2 + CELL * k
    ok = (centre <= hi[..., None] + EPS) & (k >= 0) & (k < CELLS)
    return centre, ok


def ego_cells(traj: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The ego footprint's cells at each waypoint: traj [..., 2] -> (cx [..., MAX_X], x mask,
    cy [..., MAX_Y], y mask); the cells are the product of the two axes' kept centres."""
    traj = np.asarray(traj, np.float64)
    x, y = traj[..., 0] + EGO_AHEAD, traj[..., 1]
    cx, okx = _axis_cells(x - EGO_LENGTH / 2, x + EGO_LENGTH / 2, MAX_X)
    cy, oky = _axis_cells(y - EGO_WIDTH / 2, y + EGO_WIDTH / 2, MAX_Y)
    return cx, okx, cy, oky


def inside_boxes(px: np.ndarray, py: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Whether points lie inside rotated boxes (edges included): px, py [...], boxes [..., 5] as
    (x, y, length, width, yaw), broadcast against the points -> bool [...]."""
    dx, dy = px - boxes[..., 0], py - boxes[..., 1]
    c, s = np.cos(boxes[..., 4]), np.sin(boxes[..., 4])
    along, across = dx * c + dy * s, -dx * s + dy * c
    return (np.abs(along) <= boxes[..., 2] / 2 + EPS) & (np.abs(across) <= boxes[..., 3] / 2 + EPS)


def occupancy(boxes: np.ndarray) -> np.ndarray:
    """The raster itself, for one step: boxes [K, 5] -> bool [CELLS (x), CELLS (y)]; each cell is
    occupied when its centre lies in a box. A reference for ``vad_collisions`` and for pictures."""
    g = cell_centres()
    px, py = np.meshgrid(g, g, indexing="ij")  # [CELLS, CELLS]
    occ = np.zeros((CELLS, CELLS), bool)
    for b in np.asarray(boxes, np.float64):
        occ |= inside_boxes(px, py, b)
    return occ


def vad_collisions(
    traj: np.ndarray, agent_boxes_future: np.ndarray, agent_future_mask: np.ndarray, agent_cls: np.ndarray
) -> np.ndarray:
    """VAD's collision at each waypoint: traj [N, 6, 2]; agent_boxes_future [N, A, 6, 5] as (x, y,
    length, width, yaw) of the box centre; agent_future_mask bool [N, A, 6]; agent_cls int [N, A]
    -> bool [N, 6]."""
    traj = np.asarray(traj, np.float64)
    boxes = np.nan_to_num(np.asarray(agent_boxes_future, np.float64))  # masked slots may hold NaN
    counted = np.isin(np.asarray(agent_cls), VAD_CLASSES)[..., None] & np.asarray(agent_future_mask, bool)
    # Only agents whose circumscribed circle meets the footprint's can hold one of its cells.
    ctr = traj + np.array([EGO_AHEAD, 0.0])  # [N, 6, 2] footprint centres
    gap = np.linalg.norm(ctr[:, None] - boxes[..., :2], axis=-1)  # [N, A, 6]
    reach = np.hypot(EGO_LENGTH, EGO_WIDTH) / 2 + np.hypot(boxes[..., 2], boxes[..., 3]) / 2
    n, a, t = np.nonzero(counted & (gap <= reach + EPS))
    cx, okx, cy, oky = ego_cells(traj[n, t])  # [P, MAX_X], [P, MAX_Y]
    b = boxes[n, a, t][:, None, None]  # [P, 1, 1, 5]
    hit = inside_boxes(cx[:, :, None], cy[:, None, :], b) & okx[:, :, None] & oky[:, None, :]
    hit = hit.any(axis=(1, 2))  # [P]
    out = np.zeros(traj.shape[:2], dtype=bool)
    out[n[hit], t[hit]] = True
    return out
