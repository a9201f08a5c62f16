"""Oriented boxes in the plane: corners, overlap (separating axis test), ego box placement."""

from __future__ import annotations

import numpy as np

from model.world.classes import EGO_LENGTH, EGO_REAR_OVERHANG, EGO_WIDTH


def box_corners(cx, cy, length, width, yaw) -> np.ndarray:
    """Corners [..., 4, 2] of boxes given by centre, size and yaw (each broadcastable)."""
    cx, cy, length, width, yaw = np.broadcast_arrays(*map(np.asarray, (cx, cy, length, width, yaw)))
    c, s = np.cos(yaw), np.sin(yaw)
    hx = np.stack([length / 2 * c, length / 2 * s], axis=-1)  # [..., 2] half-length axis
    hy = np.stack([-width / 2 * s, width / 2 * c], axis=-1)  # [..., 2] half-width axis
    ctr = np.stack([cx, cy], axis=-1)
    return np.stack([ctr + hx + hy, ctr + hx - hy, ctr - hx - hy, ctr - hx + hy], axis=-2)


def ego_box_center(x, y, yaw) -> tuple[np.ndarray, np.ndarray]:
    """Centre of the ego box for a rear-axle pose (the box extends 0.9 m behind the axle)."""
    off = EGO_LENGTH / 2 - EGO_REAR_OVERHANG
    return np.asarray(x) + off * np.cos(yaw), np.asarray(y) + off * np.sin(yaw)


def ego_corners(x, y, yaw) -> np.ndarray:
    """Ego box corners [..., 4, 2] for rear-axle poses."""
    cx, cy = ego_box_center(x, y, yaw)
    return box_corners(cx, cy, EGO_LENGTH, EGO_WIDTH, yaw)


def polygons_overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Separating-axis overlap of convex quads: a [..., 4, 2] vs b [..., 4, 2] (broadcast) -> bool [...].

    Touching edges count as no overlap, so boxes exactly side by side do not collide.
    """
    a, b = np.broadcast_arrays(a, b)
    overlap = np.ones(a.shape[:-2], dtype=bool)
    for poly in (a, b):
        for k in range(2):  # a rectangle has two distinct edge normals
            edge = poly[..., k + 1, :] - poly[..., k, :]
            axis = np.stack([-edge[..., 1], edge[..., 0]], axis=-1)[..., None, :]  # [..., 1, 2]
            pa, pb = (a * axis).sum(-1), (b * axis).sum(-1)  # [..., 4] projections
            sep = (pa.max(-1) <= pb.min(-1) + 1e-9) | (pb.max(-1) <= pa.min(-1) + 1e-9)
            overlap &= ~sep
    return overlap


def to_frame(xy: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """World points [..., 2] into the frame of ``pose`` = (x, y, yaw)."""
    x, y, yaw = pose
    c, s = np.cos(yaw), np.sin(yaw)
    d = np.asarray(xy, dtype=np.float64) - np.array([x, y])
    return np.stack([d[..., 0] * c + d[..., 1] * s, -d[..., 0] * s + d[..., 1] * c], axis=-1)


def from_frame(xy: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    """Points [..., 2] in the frame of ``pose`` back into the world."""
    x, y, yaw = pose
    c, s = np.cos(yaw), np.sin(yaw)
    xy = np.asarray(xy, dtype=np.float64)
    return np.stack([x + xy[..., 0] * c - xy[..., 1] * s, y + xy[..., 0] * s + xy[..., 1] * c], axis=-1)
