"""Stage 2's task heads on the LM's penultimate hidden states (paper §3.4), and the edits of the
BEAM tokens that the surrogate tasks make before the Q-formers read them.

Every head ends in the paper's 3 Linear layers with ReLU (``surrogate_head``). The BEV heads
must give one token per BEV cell from the 16 LM positions the BEV Q-former fills, so each cell
first asks those positions with one cross-attention (a learned query per cell).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from model.mllm.model import surrogate_head

ADD_FEATURES = 12  # an added agent's description: x, y (scaled), sin, cos yaw, log l, log w, class one-hot


class BevDecoder(nn.Module):
    """LM hidden states at the BEV positions [B, Q, H] -> ``outputs`` tokens per cell [B, N, outputs * C]."""

    def __init__(self, cells: int, lm_dim: int, token_dim: int, heads: int, outputs: int = 1):
        super().__init__()
        self.cells = nn.Parameter(torch.randn(cells, lm_dim) * 0.02)
        self.attn = nn.MultiheadAttention(lm_dim, heads, batch_first=True)
        self.norm = nn.LayerNorm(lm_dim)
        self.head = surrogate_head(lm_dim, outputs * token_dim)

    def forward(self, hidden: Tensor) -> Tensor:
        q = self.cells.unsqueeze(0).expand(hidden.shape[0], -1, -1)  # [B, N, H]
        x = self.norm(q + self.attn(q, hidden, hidden, need_weights=False)[0])
        return self.head(x)


def mask_bev(bev: Tensor, ratio: float, mask_token: Tensor, gen: torch.Generator | None = None
             ) -> tuple[Tensor, Tensor]:  # fmt: skip
    """Replace a random ``ratio`` of each sample's BEV tokens [B, N, C] by ``mask_token`` [C].
    Returns the masked tokens and which were masked, bool [B, N]; the rest are left as they are."""
    b, n, _ = bev.shape
    k = max(1, round(ratio * n))
    scores = torch.rand(b, n, generator=gen).to(bev.device)
    masked = torch.zeros(b, n, dtype=torch.bool, device=bev.device)
    masked.scatter_(1, scores.topk(k, dim=1).indices, True)
    return torch.where(masked[..., None], mask_token.to(bev.dtype), bev), masked


def add_features(box: Tensor, cls: Tensor, classes: int) -> Tensor:
    """The added agent's description: box [B, 7] (x, y, z, l, w, h, yaw), cls int64 [B] -> [B, 12]."""
    x, y, yaw = box[:, 0] / 30.0, box[:, 1] / 15.0, box[:, 6]
    size = box[:, 3:5].clamp(min=0.1).log()
    onehot = nn.functional.one_hot(cls.clamp(0, classes - 1), classes).to(box.dtype)
    return torch.cat([torch.stack([x, y, yaw.sin(), yaw.cos()], 1), size, onehot], 1)


def edit_agents(
    agent_tokens: Tensor,
    agent_logits: Tensor,
    agent_centres: Tensor,
    kind: Tensor,
    added: Tensor,
    removed_xy: Tensor,
    empty: Tensor,
    active: Tensor,
) -> Tensor:
    """The agent tokens [B, A, C] with one slot changed per sample where ``active`` [B] is set.

    kind [B]: 0 add (``added`` [B, C], the new agent's token, goes in the slot the encoder
    holds emptiest: the lowest best class score of ``agent_logits`` [B, A, K]), 1 remove (the slot
    whose predicted centre ``agent_centres`` [B, A, 2] is nearest ``removed_xy`` [B, 2] becomes
    the learned ``empty`` token [C]). Every other slot and every inactive sample is unchanged.
    """
    b, a, _ = agent_tokens.shape
    emptiest = agent_logits.sigmoid().amax(-1).argmin(-1)  # [B]
    nearest = (agent_centres - removed_xy[:, None]).norm(dim=-1).argmin(-1)  # [B]
    slot = torch.where(kind == 0, emptiest, nearest)
    new = torch.where((kind == 0)[:, None], added, empty.to(added.dtype).expand(b, -1))  # [B, C]
    pick = nn.functional.one_hot(slot, a).bool() & active.bool()[:, None]  # [B, A]
    return torch.where(pick[..., None], new[:, None], agent_tokens)
