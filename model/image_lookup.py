"""Each agent query looks at the cameras where it stands (after DETR3D's feature sampling at
reference points projected through the camera matrices, one point per height).

Measured on the shipped Tiny: the backbone at an agent's pixel tells a pedestrian at 0.82 recall
(balanced logistic probe), the lifted BEV at its cell at 0.68, the nearest agent token at 0.60;
and with the refinement a query stands within 2 m of half the pedestrians within 10 m, yet names
one at 0.3 for 1% of them (docs/dima_studies.md). The BEV is a mean over six views and three heights on
3 m cells, and a pedestrian is under a third of one. So before each refinement layer a query
projects its current centre, at a few heights, into the six views, samples the backbone's
stride-8 features there (the mean over the views that see the point) and adds them, per height,
through a linear layer that starts at zero: the planner is unchanged at initialisation. The centre
is detached, as the refinement's is.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from model.projection import sample_in_views

HEIGHTS_M = (0.5, 1.0, 1.6)  # above the ground: a pedestrian's legs, hips, shoulders; a car's body


def sample_views(feats: Tensor, ego2img: Tensor, image_hw: tuple[int, int], points: Tensor) -> Tensor:
    """feats [B*6, C, h, w] (the six views of each frame in a row), ego2img [B, 6, 4, 4] for images
    of size image_hw, points [B, N, 3] metres (ego frame) -> [B, N, C]: the mean of the features
    sampled where each point lands, over the views it lands in (zero where none sees it)."""
    homogeneous = torch.cat([points, torch.ones_like(points[..., :1])], -1)  # [B, N, 4]
    at, seen = sample_in_views(feats, ego2img, image_hw, homogeneous)  # [B, 6, C, N], [B, 6, N]
    w = seen.unsqueeze(2)  # [B, 6, 1, N]
    return ((at * w).sum(1) / w.sum(1).clamp(min=1.0)).transpose(1, 2)  # [B, N, C]


class ImageLookup(nn.Module):
    def __init__(self, dim: int, heights: tuple[float, ...] = HEIGHTS_M):
        super().__init__()
        self.register_buffer("heights", torch.tensor(heights), persistent=False)
        self.proj = nn.Linear(dim * len(heights), dim)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(
        self, tokens: Tensor, centres: Tensor, feats: Tensor, ego2img: Tensor, image_hw: tuple[int, int]
    ) -> Tensor:
        """tokens [B, Q, C]; centres [B, Q, 2] (x, y metres); feats, ego2img, image_hw as
        ``sample_views`` reads them -> tokens [B, Q, C] plus what the views show at the centres."""
        b, q = centres.shape[:2]
        z = len(self.heights)
        xy = centres.detach()[:, :, None, :].expand(b, q, z, 2)
        up = self.heights.view(1, 1, z, 1).expand(b, q, z, 1)
        points = torch.cat([xy, up], -1).reshape(b, q * z, 3)  # [B, Q*Z, 3], height-minor
        seen = sample_views(feats, ego2img, image_hw, points).reshape(b, q, -1)  # [B, Q, Z*C]
        return tokens + self.proj(seen)
