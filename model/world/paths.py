"""Paths that agents and the ego follow: dense polylines parametrised by arc length."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from model.world.roads import wrap_angle

STEP = 0.5  # m between path vertices


@dataclass(frozen=True)
class Path:
    """Vertices [N, 2], cumulative arc length s [N], yaw [N] and curvature [N]."""

    points: np.ndarray
    s: np.ndarray
    yaw: np.ndarray
    curvature: np.ndarray

    @classmethod
    def from_points(cls, pts: np.ndarray) -> Path:
        """Resample any polyline at STEP spacing."""
        pts = np.asarray(pts, dtype=np.float64)
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-6])
        pts = pts[keep]
        s_raw = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        s = np.arange(0.0, s_raw[-1] + 1e-9, STEP)
        dense = np.stack([np.interp(s, s_raw, pts[:, 0]), np.interp(s, s_raw, pts[:, 1])], axis=1)
        d = np.gradient(dense, axis=0)
        yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        curv = np.gradient(yaw) / STEP
        return cls(dense, s, yaw, curv)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def pose(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Position [..., 2] and yaw [...] at arc length s (clamped to the path)."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        x = np.interp(s, self.s, self.points[:, 0])
        y = np.interp(s, self.s, self.points[:, 1])
        return np.stack([x, y], axis=-1), wrap_angle(np.interp(s, self.s, self.yaw))

    def offset_pose(self, s, lateral) -> tuple[np.ndarray, np.ndarray]:
        """Pose shifted ``lateral`` metres to the left of the path."""
        xy, yaw = self.pose(s)
        normal = np.stack([-np.sin(yaw), np.cos(yaw)], axis=-1)
        return xy + np.asarray(lateral)[..., None] * normal, yaw

    def project(
        self, xy: np.ndarray, s_lo: float = 0.0, s_hi: float = np.inf
    ) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and signed lateral offset (left positive) of points [K, 2] on the path,
        searching only the stretch [s_lo, s_hi] (the hot loop of the simulation)."""
        xy = np.atleast_2d(xy)
        a = min(int(np.searchsorted(self.s, s_lo)), len(self.s) - 2)
        b = max(a + 2, int(np.searchsorted(self.s, s_hi)) + 1)
        pts = self.points[a:b]
        d = xy[:, None, :] - pts[None, :, :]
        d2 = d[..., 0] ** 2 + d[..., 1] ** 2  # [K, n]
        i = a + d2.argmin(axis=1)
        yaw = self.yaw[i]
        d = xy - self.points[i]
        along = d[:, 0] * np.cos(yaw) + d[:, 1] * np.sin(yaw)
        lat = -d[:, 0] * np.sin(yaw) + d[:, 1] * np.cos(yaw)
        return self.s[i] + along, lat

    def speed_cap(self, v_max: float, a_lat: float, decel: float) -> np.ndarray:
        """Highest comfortable speed at each vertex [N]: lateral acceleration <= a_lat on curves,
        reached by braking at ``decel`` ahead of them (a backward pass over the path)."""
        cap = np.minimum(v_max, np.sqrt(a_lat / np.maximum(np.abs(self.curvature), 1e-6)))
        for k in range(len(cap) - 2, -1, -1):
            cap[k] = min(cap[k], np.sqrt(cap[k + 1] ** 2 + 2 * decel * STEP))
        return cap


def concat(*parts: np.ndarray) -> np.ndarray:
    """Join polylines [Ni, 2] end to start, dropping duplicated joints."""
    out = [parts[0]]
    for p in parts[1:]:
        out.append(p[1:] if np.allclose(out[-1][-1], p[0]) else p)
    return np.concatenate(out, axis=0)
