"""Points of the ego frame, projected into the six views for ``grid_sample``: what lifts both the
BEV (``lift.BevLifter``, pillars of points) and the odometry's ground map (points on z = 0)."""

from __future__ import annotations

import torch
from torch import Tensor


def to_views(ego2img: Tensor, points: Tensor, image_hw: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """ego2img [B, 6, 4, 4], homogeneous points [N, 4] or, one set per frame, [B, N, 4] (ego frame,
    metres), for images of size image_hw -> (grid [B, 6, N, 2] in grid_sample's [-1, 1]
    coordinates, valid [B, 6, N]: the point lies in front of the camera and inside its image)."""
    if points.dim() == 3:
        proj = torch.einsum("bkij,bnj->bkni", ego2img, points)  # [B, 6, N, 4]
    else:
        proj = torch.einsum("bkij,nj->bkni", ego2img, points)
    depth = proj[..., 2]
    uv = proj[..., :2] / depth.clamp(min=1e-3).unsqueeze(-1)
    h, w = image_hw
    grid = torch.stack([uv[..., 0] / w * 2 - 1, uv[..., 1] / h * 2 - 1], -1)
    return grid, (depth > 0.1) & (grid.abs() <= 1).all(-1)
