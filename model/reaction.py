"""The reaction split of DESIGN §5 (numpy only): does the planner slow for what it sees?

The split holds the frames where the expert slows for what is ahead: its 3 s distance (arc length
along its 6 waypoints from the origin) is at least ``MARGIN`` shorter than constant velocity's. A
method is scored by the share of those frames where its own plan shortens by as much: a planner
that only extrapolates its ego status scores 0, one that sees and reacts approaches 1.
"""

from __future__ import annotations

import numpy as np

MARGIN = 1.0  # m


def arc_length(traj: np.ndarray) -> np.ndarray:
    """Distance along a trajectory from the origin: traj [N, T, 2] -> [N] (m)."""
    traj = np.asarray(traj, np.float64)
    pts = np.concatenate([np.zeros_like(traj[:, :1]), traj], axis=1)  # [N, T + 1, 2]
    return np.linalg.norm(np.diff(pts, axis=1), axis=-1).sum(1)


def shortens(traj: np.ndarray, reference: np.ndarray, margin: float = MARGIN) -> np.ndarray:
    """Whether each trajectory [N, T, 2] covers at least ``margin`` less than reference [N, T, 2]."""
    return arc_length(traj) <= arc_length(reference) - margin


def reaction_split(gt: np.ndarray, gt_mask: np.ndarray, cv: np.ndarray) -> np.ndarray:
    """The split: frames with a fully valid future [N] where the expert gt [N, 6, 2] shortens
    against constant velocity cv [N, 6, 2]; gt_mask bool [N, 6] -> bool [N]."""
    return np.asarray(gt_mask, bool).all(-1) & shortens(gt, cv)
