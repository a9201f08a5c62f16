"""The six-camera rig of DESIGN §3: intrinsics, extrinsics, ``ego2img`` and ray directions.

Camera frames follow OpenCV: x right, y down, z forward. The ego frame is x forward, y left,
z up with its origin at the rear axle on the ground. Mounting positions are nuScenes' own
(rounded), so the geometry a model learns here transfers in spirit to real rigs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

CAMERAS: tuple[str, ...] = (
    "CAM_FRONT",
    "CAM_FRONT_RIGHT",
    "CAM_FRONT_LEFT",
    "CAM_BACK",
    "CAM_BACK_LEFT",
    "CAM_BACK_RIGHT",
)

# name: (x, y, z of the optical centre in the ego frame [m], yaw [deg], horizontal FOV [deg])
_MOUNTS: dict[str, tuple[float, float, float, float, float]] = {
    "CAM_FRONT": (1.70, 0.00, 1.51, 0.0, 70.0),
    "CAM_FRONT_RIGHT": (1.55, -0.49, 1.50, -55.0, 70.0),
    "CAM_FRONT_LEFT": (1.52, 0.49, 1.51, 55.0, 70.0),
    "CAM_BACK": (0.03, 0.00, 1.57, 180.0, 110.0),
    "CAM_BACK_LEFT": (1.04, 0.48, 1.56, 110.0, 70.0),
    "CAM_BACK_RIGHT": (1.04, -0.48, 1.56, -110.0, 70.0),
}


@dataclass(frozen=True)
class Camera:
    """One pinhole camera. ``intrinsics`` is 3x3, ``ego2cam`` 4x4, ``ego2img`` their 4x4 product."""

    name: str
    height: int
    width: int
    intrinsics: np.ndarray
    ego2cam: np.ndarray

    @property
    def ego2img(self) -> np.ndarray:
        k4 = np.eye(4)
        k4[:3, :3] = self.intrinsics
        return k4 @ self.ego2cam

    @property
    def position(self) -> np.ndarray:
        """Optical centre in the ego frame, shape [3]."""
        rot, trans = self.ego2cam[:3, :3], self.ego2cam[:3, 3]
        return -rot.T @ trans

    def rays(self) -> np.ndarray:
        """Unit ray directions in the ego frame through every pixel centre, shape [H, W, 3]."""
        v, u = np.mgrid[0 : self.height, 0 : self.width].astype(np.float64) + 0.5
        pix = np.stack([u, v, np.ones_like(u)], axis=-1)  # [H, W, 3]
        cam_dirs = pix @ np.linalg.inv(self.intrinsics).T
        ego_dirs = cam_dirs @ self.ego2cam[:3, :3]  # R^T d for each row vector d
        return ego_dirs / np.linalg.norm(ego_dirs, axis=-1, keepdims=True)


def project(points: np.ndarray, ego2img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project ego-frame points [N, 3] through one ``ego2img`` [4, 4].

    Returns pixel coordinates [N, 2] (u right, v down; pixel (i, j) spans [j, j+1) x [i, i+1))
    and depth [N] along the optical axis; depth <= 0 means behind the camera.
    """
    homo = np.concatenate([points, np.ones((len(points), 1))], axis=1) @ ego2img.T  # [N, 4]
    depth = homo[:, 2]
    safe = np.where(np.abs(depth) < 1e-9, 1e-9, depth)
    return homo[:, :2] / safe[:, None], depth


@dataclass(frozen=True)
class CameraRig:
    """The six cameras at one image size, in the order of ``CAMERAS``."""

    cameras: tuple[Camera, ...]

    @classmethod
    def build(cls, height: int, width: int) -> CameraRig:
        cams = []
        for name in CAMERAS:
            x, y, z, yaw_deg, hfov_deg = _MOUNTS[name]
            yaw = np.deg2rad(yaw_deg)
            fx = (width / 2.0) / np.tan(np.deg2rad(hfov_deg) / 2.0)
            intr = np.array([[fx, 0.0, width / 2.0], [0.0, fx, height / 2.0], [0.0, 0.0, 1.0]])
            forward = np.array([np.cos(yaw), np.sin(yaw), 0.0])
            right = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
            down = np.array([0.0, 0.0, -1.0])
            rot = np.stack([right, down, forward])  # rows: camera axes in the ego frame
            ego2cam = np.eye(4)
            ego2cam[:3, :3] = rot
            ego2cam[:3, 3] = -rot @ np.array([x, y, z])
            cams.append(Camera(name, height, width, intr, ego2cam))
        return cls(tuple(cams))

    @property
    def ego2img(self) -> np.ndarray:
        """Stacked ``ego2img`` of the six cameras, float32 [6, 4, 4]."""
        return np.stack([c.ego2img for c in self.cameras]).astype(np.float32)
