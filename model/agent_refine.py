"""Agent decoder layers that look near their previous estimate, each supervised (after SMCA-DETR's
spatially modulated cross-attention and Deformable DETR's iterative box refinement).

Measured on the 4,000-step Tiny control (3,000 val frames): a pedestrian within 10 m, 20 to 55
pixels tall in its camera, has any agent query within 2 m of it only 29% of the time (cars 87%),
whatever its bearing, and no query near one scores it a pedestrian at 0.3. One decoder layer of
global attention over the BEV must place every query from its content alone, and it settles where
the large, common agents are. So after the decoder, each refinement layer reads the BEV again with
its cross-attention biased towards the cell its query's box head last pointed at: a Gaussian in
metres, ``-d^2 / (2 sigma_h^2)`` added to head h's logits, sigma learned per head and layer
(starting from 3 to 24 m). The centre is detached, as Deformable DETR detaches its references
between layers. The box and class heads are shared by every layer, and every layer's output is
supervised (``aux_agents``: DETR's auxiliary decoding losses), so each learns to place a query.

A refinement layer starts as a copy of the trained decoder layer (``copy_from``) behind a gate at
zero: at initialisation the tokens, and so the plans, are the planner's own. With ``look`` each
layer first adds what the cameras show at the query's centre (``image_lookup``, from zero).
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch
from torch import Tensor, nn

from model.decoder import DecoderLayer
from model.image_lookup import ImageLookup
from model.world.labels import RANGE_X, RANGE_Y

SIGMA_M = (3.0, 24.0)  # the heads' starting widths, geometrically spaced between these


class AgentRefiner(nn.Module):
    def __init__(self, layers: int, bev_size: tuple[int, int], layer: DecoderLayer, look: bool = False):
        """``layers`` copies of ``layer`` (its width and heads), over a BEV grid of ``bev_size``
        cells; with ``look``, an image lookup before each."""
        super().__init__()
        self.heads = heads = layer.cross_attn.num_heads
        self.layers = nn.ModuleList(copy.deepcopy(layer) for _ in range(layers))
        dim = layer.cross_attn.embed_dim
        self.lookups = nn.ModuleList(ImageLookup(dim) for _ in range(layers)) if look else None
        self.gates = nn.Parameter(torch.zeros(layers))
        lo, hi = SIGMA_M
        sigma = torch.logspace(torch.log10(torch.tensor(lo)), torch.log10(torch.tensor(hi)), heads)
        self.log_sigma = nn.Parameter(sigma.log().repeat(layers, 1))  # [L, H]
        nx, ny = bev_size
        xs = (torch.arange(nx) + 0.5) / nx * 2 * RANGE_X - RANGE_X
        ys = (torch.arange(ny) + 0.5) / ny * 2 * RANGE_Y - RANGE_Y
        cells = torch.stack(torch.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)  # [nx*ny, 2], x-major
        self.register_buffer("cells", cells, persistent=False)

    @torch.no_grad()
    def copy_from(self, layer: DecoderLayer) -> None:
        """Start every refinement layer as ``layer`` (the trained decoder's last)."""
        for own in self.layers:
            own.load_state_dict(layer.state_dict())

    def bias(self, centres: Tensor, k: int) -> Tensor:
        """centres [B, Q, 2] metres -> layer k's additive attention bias [B*H, Q, M] (batch-major,
        as ``nn.MultiheadAttention`` reads a 3-D mask)."""
        b, q = centres.shape[:2]
        d2 = (centres[:, :, None, :] - self.cells).square().sum(-1)  # [B, Q, M]
        inv = 0.5 * torch.exp(-2 * self.log_sigma[k])  # [H]: 1 / (2 sigma^2)
        return (-d2[:, None] * inv[None, :, None, None]).reshape(b * self.heads, q, -1)

    def forward(
        self,
        tokens: Tensor,
        pos: Tensor,
        bev: Tensor,
        bev_pos: Tensor,
        centre_of: Callable[[Tensor], Tensor],
        views: tuple[Tensor, Tensor, tuple[int, int]] | None = None,
    ) -> list[Tensor]:
        """tokens, pos [B, Q, C]; bev, bev_pos [B, M, C]; ``centre_of`` tokens -> centres [B, Q, 2]
        (the shared box head); views: the backbone's features [B*6, C, h, w], ego2img [B, 6, 4, 4]
        and the image size, for the lookups. Returns the tokens after each layer, the last the
        final ones."""
        out = []
        for k, layer in enumerate(self.layers):
            centres = centre_of(tokens).detach()
            if self.lookups is not None:
                tokens = self.lookups[k](tokens, centres, *views)
            mask = self.bias(centres, k)
            tokens = tokens + self.gates[k] * (layer(tokens, pos, bev, bev_pos, mask) - tokens)
            out.append(tokens)
        return out
