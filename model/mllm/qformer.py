"""Q-former adapters (paper §3.2, after Matryoshka's query transformer): one per BEAM token kind.

Each holds a few learned queries that cross-attend its kind of token (BEV cells, the ego token,
agent or map queries) and is projected to the LM's width, so a scene reaches the LM as a short,
fixed-length sequence whatever the encoder's grid, and each kind keeps its own adapter.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from model.decoder import DecoderLayer
from model.mllm.config import MLLMConfig

KINDS: tuple[str, ...] = ("bev", "agent", "map", "ego")  # LM order: the ego last, after what it sees


class QFormer(nn.Module):
    """``num_queries`` learned queries x ``layers`` DETR decoder layers over one kind of token."""

    def __init__(self, num_tokens: int, num_queries: int, dim: int, out_dim: int, layers: int, heads: int):
        super().__init__()
        self.queries = nn.Parameter(torch.randn(num_queries, dim) * 0.02)
        self.query_pos = nn.Parameter(torch.randn(num_queries, dim) * 0.02)
        self.token_pos = nn.Parameter(torch.randn(num_tokens, dim) * 0.02)  # which cell / slot
        self.layers = nn.ModuleList(DecoderLayer(dim, heads) for _ in range(layers))
        self.proj = nn.Sequential(nn.Linear(dim, out_dim), nn.LayerNorm(out_dim))

    def forward(self, tokens: Tensor) -> Tensor:
        """tokens [B, N, C] -> [B, Q, out_dim]."""
        b = tokens.shape[0]
        q = self.queries.unsqueeze(0).expand(b, -1, -1)
        q_pos = self.query_pos.unsqueeze(0).expand(b, -1, -1)
        pos = self.token_pos.unsqueeze(0).expand(b, -1, -1)
        for layer in self.layers:
            q = layer(q, q_pos, tokens, pos)
        return self.proj(q)


class SceneAdapter(nn.Module):
    """The four Q-formers; their outputs concatenated in ``KINDS`` order, plus a learned
    embedding per kind so the LM can tell them apart."""

    def __init__(self, cfg: MLLMConfig, lm_dim: int):
        super().__init__()
        sizes = {
            "bev": (cfg.bev_tokens, cfg.bev_queries),
            "agent": (cfg.agent_tokens, cfg.agent_queries),
            "map": (cfg.map_tokens, cfg.map_queries),
            "ego": (1, cfg.ego_queries),
        }
        self.qformers = nn.ModuleDict(
            {
                k: QFormer(n, q, cfg.token_dim, lm_dim, cfg.qformer_layers, cfg.qformer_heads)
                for k, (n, q) in sizes.items()
            }
        )
        self.kind = nn.ParameterDict({k: nn.Parameter(torch.zeros(lm_dim)) for k in KINDS})

    def forward(self, beam: dict[str, Tensor]) -> Tensor:
        """beam: bev [B, 200, C], agent [B, 24, C], map [B, 16, C], ego [B, 1, C] (Tiny's sizes)
        -> scene tokens [B, S, H], S = the queries of all four kinds."""
        return torch.cat([self.qformers[k](beam[k]) + self.kind[k] for k in KINDS], 1)
