"""Agent queries that start where the dense BEV heatmap is hottest (TransFusion, Bai et al. 2022).

Learned DETR queries must each find their way to an object; on this budget they settle on the
class that is common and large (cars) and never learn the rest, though the dense BEV head beside
them tells a pedestrian's cell from an empty one (val AUROC 0.88 in the shipped Tiny, cyclists
0.96, barriers 0.96). So here the K queries are the K highest (class, cell) scores of that head:
each starts as the BEV token of its cell plus an embedding of the class that fired, positioned
at the cell, and the decoder refines it. A query's centre is its cell's centre plus a bounded
offset, so a query cannot wander off the object it was seeded on.

The selection is a ``topk`` on detached scores: it chooses where to look, and the gradient
reaches the BEV through the tokens gathered, not through the choice.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from model.world.labels import RANGE_X, RANGE_Y

REACH_CELLS = 2.0  # a query's centre stays within this many cells of the cell it was seeded on
LEARNED_KEYS = ("encoder.agents.content", "encoder.agents.pos")  # what seeded queries replace


def unseeded(state: dict) -> dict:
    """A learned-query planner's weights (split names) less its learned agent queries, to start a
    seeded planner from: every other weight has the same shape and meaning."""
    return {k: v for k, v in state.items() if k not in LEARNED_KEYS}


class HeatmapQueries(nn.Module):
    def __init__(self, num: int, dim: int, classes: int, bev_size: tuple[int, int]):
        super().__init__()
        nx, ny = bev_size
        self.num, self.cells = num, nx * ny
        self.class_embed = nn.Embedding(classes, dim)
        nn.init.normal_(self.class_embed.weight, std=0.02)  # small beside the cell's token at first
        xs = (torch.arange(nx) + 0.5) / nx * 2 * RANGE_X - RANGE_X
        ys = (torch.arange(ny) + 0.5) / ny * 2 * RANGE_Y - RANGE_Y
        gx, gy = torch.meshgrid(xs, ys, indexing="ij")  # cell order of bev.flatten(2): x major
        self.register_buffer("centres", torch.stack([gx, gy], -1).reshape(-1, 2), persistent=False)
        reach = torch.tensor([2 * RANGE_X / nx, 2 * RANGE_Y / ny]) * REACH_CELLS
        self.register_buffer("reach", reach, persistent=False)

    def forward(self, heat: Tensor, bev_tokens: Tensor, bev_pos: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """heat [B, C, nx, ny] (the dense agent head's logits), bev_tokens and bev_pos [B, nx*ny, D]
        -> the queries' content [B, K, D], positions [B, K, D] and reference centres [B, K, 2] (m)."""
        d = bev_tokens.shape[-1]
        top = heat.detach().flatten(1).topk(self.num, dim=1).indices  # [B, K] over C * nx * ny
        cls = torch.div(top, self.cells, rounding_mode="floor")  # [B, K]
        cell = top - cls * self.cells  # [B, K]
        at = cell.unsqueeze(-1).expand(-1, -1, d)  # [B, K, D]
        content = bev_tokens.gather(1, at) + self.class_embed(cls)
        return content, bev_pos.gather(1, at), self.centres[cell]

    def place(self, ref: Tensor, raw: Tensor) -> Tensor:
        """ref [B, K, 2] and the box head's raw centre [B, K, 2] -> centres [B, K, 2] in metres."""
        return ref + torch.tanh(raw) * self.reach
