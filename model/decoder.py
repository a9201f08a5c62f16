"""The transformer pieces the planner and the MLLM's Q-formers share: a DETR decoder layer (post-norm)
and a query decoder over the BEV tokens."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class DecoderLayer(nn.Module):
    """Self-attention among queries, cross-attention to memory, feed-forward (post-norm, as DETR)."""

    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(dim, heads, batch_first=True)
        self.ffn = nn.Sequential(nn.Linear(dim, 2 * dim), nn.ReLU(), nn.Linear(2 * dim, dim))
        self.norms = nn.ModuleList(nn.LayerNorm(dim) for _ in range(3))

    def forward(
        self, q: Tensor, q_pos: Tensor, memory: Tensor, mem_pos: Tensor, cross_bias: Tensor | None = None
    ) -> Tensor:
        """q [B, Q, C], memory [B, M, C] (with positional embeddings of the same shapes);
        cross_bias [B*heads, Q, M] (optional) is added to the cross-attention's logits."""
        x = q + q_pos
        q = self.norms[0](q + self.self_attn(x, x, q, need_weights=False)[0])
        kv = memory + mem_pos
        if cross_bias is None:
            seen = self.cross_attn(q + q_pos, kv, memory, need_weights=False)[0]
        else:
            seen = self.biased_cross(q + q_pos, kv, memory, cross_bias)
        q = self.norms[1](q + seen)
        return self.norms[2](q + self.ffn(q))

    def biased_cross(self, q: Tensor, k: Tensor, v: Tensor, bias: Tensor) -> Tensor:
        """The cross-attention with ``bias`` [B*heads, Q, M] added to its logits, written out on the
        module's own weights: ``nn.MultiheadAttention`` given a 3-D mask does not export with a
        dynamic batch in this torch. q [B, Q, C], k and v [B, M, C] -> [B, Q, C]."""
        attn = self.cross_attn
        h, (b, n, c) = attn.num_heads, q.shape
        wq, wk, wv = attn.in_proj_weight.chunk(3)
        bq, bk, bv = attn.in_proj_bias.chunk(3)

        def split(x: Tensor, w: Tensor, bias_: Tensor) -> Tensor:  # [B, L, C] -> [B, H, L, C/H]
            return F.linear(x, w, bias_).reshape(b, x.shape[1], h, c // h).transpose(1, 2)

        logits = split(q, wq, bq) @ split(k, wk, bk).transpose(-1, -2) / (c // h) ** 0.5  # [B, H, Q, M]
        weights = torch.softmax(logits + bias.reshape(b, h, n, -1), -1)
        out = (weights @ split(v, wv, bv)).transpose(1, 2).reshape(b, n, c)  # [B, Q, C]
        return attn.out_proj(out)


def mlp(dim: int, out: int, hidden: int | None = None) -> nn.Sequential:
    hidden = hidden or dim
    return nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, out))


class QueryDecoder(nn.Module):
    """Queries decoded against the BEV tokens (agents or map elements): learned ones, or (with
    ``learned=False``) the ones the caller seeds (``model.heatmap_queries``)."""

    def __init__(self, num: int, dim: int, heads: int, layers: int, learned: bool = True):
        super().__init__()
        if learned:
            self.content = nn.Parameter(torch.randn(num, dim) * 0.02)
            self.pos = nn.Parameter(torch.randn(num, dim) * 0.02)
        self.layers = nn.ModuleList(DecoderLayer(dim, heads) for _ in range(layers))

    def forward(self, bev: Tensor, bev_pos: Tensor, seeds: tuple[Tensor, Tensor] | None = None) -> Tensor:
        """bev [B, M, C] (and seeds: content and positions [B, Q, C]) -> query tokens [B, Q, C]."""
        b = bev.shape[0]
        if seeds is None:
            q = self.content.unsqueeze(0).expand(b, -1, -1)
            pos = self.pos.unsqueeze(0).expand(b, -1, -1)
        else:
            q, pos = seeds
        for layer in self.layers:
            q = layer(q, pos, bev, bev_pos)
        return q
