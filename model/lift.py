"""Images to BEV: each BEV cell lifts pillars of points through ``ego2img`` into the six views and
averages the backbone features sampled there (BEVFormer's spatial cross-attention, simplified)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from model.config import PlannerConfig
from model.projection import sample_in_views
from model.world.labels import RANGE_X, RANGE_Y

NUM_CAMS = 6


class BevLifter(nn.Module):
    """BEVFormer-style spatial cross-attention, simplified: each BEV cell lifts a pillar of points,
    projects them through ``ego2img`` into every view and averages the features sampled where a
    point lands inside a view (masked elsewhere). With ``lift_subdiv`` s > 1 a cell lifts s x s
    pillars and a learned s x s patch embedding (a strided conv, starting as their mean) folds
    them into its token, so an object smaller than a cell is sampled wherever it stands in it.
    With ``lift_mix_heights`` each height is averaged over the views that see it and a learned
    1x1 mix of the heights (starting as their mean) makes the token, so the point above a
    pedestrian's head need not weigh as much as the two on its body."""

    def __init__(self, cfg: PlannerConfig):
        super().__init__()
        nx, ny = cfg.bev_size
        s = cfg.lift_subdiv
        self.nx, self.ny, self.nz, self.s = nx, ny, len(cfg.pillar_heights), s
        xs = (torch.arange(nx * s) + 0.5) / (nx * s) * 2 * RANGE_X - RANGE_X
        ys = (torch.arange(ny * s) + 0.5) / (ny * s) * 2 * RANGE_Y - RANGE_Y
        zs = torch.tensor(cfg.pillar_heights)
        gx, gy, gz = torch.meshgrid(xs, ys, zs, indexing="ij")
        pts = torch.stack([gx, gy, gz, torch.ones_like(gx)], -1).reshape(-1, 4)  # [nx*s*ny*s*nz, 4]
        self.register_buffer("points", pts, persistent=False)
        self.pos = nn.Parameter(torch.randn(cfg.dim, nx, ny) * 0.02)
        self.mix = None
        if cfg.lift_mix_heights:
            nz, d = self.nz, cfg.dim
            self.mix = nn.Conv2d(d * nz, d, 1)  # input channel c * nz + z: channel c at height z
            with torch.no_grad():
                self.mix.weight.copy_(torch.eye(d).repeat_interleave(nz, 1)[:, :, None, None] / nz)
                self.mix.bias.zero_()
        self.fold = None
        if s > 1:
            self.fold = nn.Conv2d(cfg.dim, cfg.dim, s, stride=s)
            with torch.no_grad():
                self.fold.weight.copy_(torch.eye(cfg.dim)[:, :, None, None].expand(-1, -1, s, s) / s**2)
                self.fold.bias.zero_()

    def forward(self, feats: Tensor, ego2img: Tensor, image_hw: tuple[int, int]) -> Tensor:
        """feats [B*6, C, h, w], ego2img [B, 6, 4, 4] for images of size image_hw -> BEV [B, C, nx, ny]."""
        b = ego2img.shape[0]
        c = feats.shape[1]
        fx, fy = self.nx * self.s, self.ny * self.s
        sampled, seen = sample_in_views(feats, ego2img, image_hw, self.points)  # [B, 6, C, N], [B, 6, N]
        sampled = sampled.reshape(b, NUM_CAMS, c, fx * fy, self.nz)  # [B, 6, C, pillars, heights]
        w = seen.reshape(b, NUM_CAMS, 1, fx * fy, self.nz)
        if self.mix is None:
            bev = (sampled * w).sum((1, 4)) / w.sum((1, 4)).clamp(min=1.0)  # [B, C, pillars]
            bev = bev.reshape(b, c, fx, fy)
        else:
            per_height = (sampled * w).sum(1) / w.sum(1).clamp(min=1.0)  # [B, C, pillars, heights]
            per_height = per_height.reshape(b, c, fx, fy, self.nz).permute(0, 1, 4, 2, 3)  # [B, C, Z, fx, fy]
            bev = self.mix(per_height.reshape(b, c * self.nz, fx, fy))  # [B, C, fx, fy]
        if self.fold is not None:
            bev = self.fold(bev)  # [B, C, nx, ny]
        return bev + self.pos
