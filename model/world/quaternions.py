"""Rotations as the [w, x, y, z] unit quaternions that nuScenes' tables store (ego poses, boxes,
camera calibrations), for the export to nuScenes' format."""

from __future__ import annotations

import numpy as np


def quaternion_yaw(yaw: float) -> list[float]:
    """[w, x, y, z] of a rotation by ``yaw`` about z."""
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


def quaternion_matrix(rot: np.ndarray) -> list[float]:
    """[w, x, y, z] of a proper rotation matrix [3, 3] (Shepperd's method, w >= 0)."""
    w = np.sqrt(max(0.0, 1 + np.trace(rot))) / 2
    x = np.copysign(np.sqrt(max(0.0, 1 + rot[0, 0] - rot[1, 1] - rot[2, 2])) / 2, rot[2, 1] - rot[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1 - rot[0, 0] + rot[1, 1] - rot[2, 2])) / 2, rot[0, 2] - rot[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1 - rot[0, 0] - rot[1, 1] + rot[2, 2])) / 2, rot[1, 0] - rot[0, 1])
    q = np.array([w, x, y, z])
    return [float(v) for v in q / np.linalg.norm(q)]
