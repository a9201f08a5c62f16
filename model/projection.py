"""Points of the ego frame, projected into the six views and sampled there: what lifts the BEV
(``lift.BevLifter``, pillars of points), the odometry's ground map (points on z = 0) and each
agent query's look at the cameras (``image_lookup``, points at its centre)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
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


def sample_in_views(
    feats: Tensor, ego2img: Tensor, image_hw: tuple[int, int], points: Tensor
) -> tuple[Tensor, Tensor]:
    """feats [B*6, C, h, w] (each frame's six views in a row), ego2img [B, 6, 4, 4] for images of
    size image_hw, homogeneous points [N, 4] or [B, N, 4] -> (sampled [B, 6, C, N]: bilinear, zero
    outside a view; seen [B, 6, N] float: 1 where the point lands in the view)."""
    b, views = ego2img.shape[:2]
    grid, valid = to_views(ego2img, points, image_hw)  # [B, 6, N, 2], [B, 6, N]
    n = grid.shape[2]
    at = F.grid_sample(feats, grid.reshape(b * views, n, 1, 2), mode="bilinear", align_corners=False)
    return at.reshape(b, views, feats.shape[1], n), valid.float()  # [B*6, C, N, 1] -> [B, 6, C, N]
