"""Each agent token reads the encoded BEV at its own predicted centre (after Deformable DETR's
reference points, with one point per query).

Probes of the shipped Tiny (logistic, on 4,707 val agents) found where an agent's class is lost:
the backbone at the agent's pixel tells it at 0.87 balanced accuracy, the encoded BEV at its cell
at 0.82 (pedestrians 0.81 recall), but the agent token of the nearest query at 0.69: one decoder
layer of cross-attention over 200 cells blurs what the agent's own cell says. So after decoding,
a query looks up the BEV where its box head put it and adds that feature, through a linear layer
that starts at zero (the planner is unchanged at initialisation), before the class, velocity and
motion heads, the planner and the MLLM read the token. The centre is detached for the lookup: the
box head learns where from its own loss, not from what the lookup would like to find.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from model.world.labels import RANGE_X, RANGE_Y


class BevReadout(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.proj = nn.Linear(dim, dim)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, tokens: Tensor, centres: Tensor, bev: Tensor) -> Tensor:
        """tokens [B, Q, C], centres [B, Q, 2] (x, y in metres), bev [B, C, nx, ny] -> tokens [B, Q, C]."""
        b, q = centres.shape[:2]
        c = centres.detach()
        # grid_sample's last axis indexes the width (the BEV's y), the one before it the height (x)
        grid = torch.stack([c[..., 1] / RANGE_Y, c[..., 0] / RANGE_X], -1).view(b, q, 1, 2)
        at = F.grid_sample(bev, grid, mode="bilinear", padding_mode="border", align_corners=False)
        return tokens + self.proj(at[..., 0].transpose(1, 2))  # [B, C, Q, 1] -> [B, Q, C]
