"""Rigid transforms between nuScenes' frames: global, ego (at a sample_data's time) and camera.

nuScenes stores each pose as a translation and a [w, x, y, z] quaternion mapping the child frame
into its parent: ``ego_pose`` maps ego -> global, ``calibrated_sensor`` maps sensor -> ego. Its
ego frame is the world's (x forward, y left, z up, origin at the rear axle), so no axis swap.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pyquaternion import Quaternion


def pose_matrix(translation, rotation) -> np.ndarray:
    """4x4 child -> parent of a nuScenes record's ``translation`` [3] and ``rotation`` [w, x, y, z]."""
    out = np.eye(4)
    out[:3, :3] = Quaternion(rotation).rotation_matrix
    out[:3, 3] = translation
    return out


def wrap(angle: np.ndarray | float) -> np.ndarray:
    return np.angle(np.exp(1j * np.asarray(angle)))


def yaw_of(rotation) -> float:
    """Heading about z of a [w, x, y, z] rotation (the yaw of yaw-pitch-roll)."""
    return float(Quaternion(rotation).yaw_pitch_roll[0])


@dataclass(frozen=True)
class EgoFrame:
    """The ego frame of one sample: ``global_from_ego`` [4, 4] and its heading in the global frame."""

    global_from_ego: np.ndarray
    yaw: float

    @classmethod
    def of(cls, ego_pose: dict) -> EgoFrame:
        return cls(pose_matrix(ego_pose["translation"], ego_pose["rotation"]), yaw_of(ego_pose["rotation"]))

    @property
    def ego_from_global(self) -> np.ndarray:
        return np.linalg.inv(self.global_from_ego)

    @property
    def xy(self) -> np.ndarray:
        return self.global_from_ego[:2, 3]

    def points(self, xyz: np.ndarray) -> np.ndarray:
        """Global points [N, 3] -> this ego frame [N, 3]."""
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        inv = self.ego_from_global
        return xyz @ inv[:3, :3].T + inv[:3, 3]

    def points_2d(self, xy: np.ndarray) -> np.ndarray:
        """Global ground points [N, 2] (z = 0) -> this ego frame [N, 2]."""
        xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        return self.points(np.concatenate([xy, np.zeros((len(xy), 1))], axis=1))[:, :2]

    def vectors(self, v: np.ndarray) -> np.ndarray:
        """Global vectors [N, 3] (velocities) -> this ego frame [N, 3]."""
        return np.asarray(v, dtype=np.float64).reshape(-1, 3) @ self.global_from_ego[:3, :3]


def ego2img(
    intrinsic, cam_from_ego: np.ndarray, ego_cam: EgoFrame, ref: EgoFrame, scale: tuple[float, float]
):
    """``ego2img`` [4, 4] of one camera in the sample's reference ego frame.

    A camera fires a few tens of ms away from the reference sensor, when the ego was elsewhere:
    ref ego -> global -> ego at the camera's time -> camera -> pixels. ``scale`` (sx, sy) resizes
    the image: pixel edges at integers, so the intrinsics' first two rows scale as they are.
    """
    k4 = np.eye(4)
    k4[:3, :3] = np.asarray(intrinsic, dtype=np.float64)
    k4[0] *= scale[0]
    k4[1] *= scale[1]
    return k4 @ cam_from_ego @ ego_cam.ego_from_global @ ref.global_from_ego
