"""The tag pointer: one extra scene token, read where the question's object tag points.

Most perception and prediction questions name an object by a DriveLM tag ``<cK,CAM,u,v>`` (its
camera and pixel). A 7B LM learns to ground those digits from pretraining; our small LM, reading
the tag as digit tokens against question-agnostic Q-former outputs, barely did (class of a tagged
object: +3 points over blind, where a probe of the same encoder tokens gains +28). So the tag's
camera and pixel become a query (Fourier features, an MLP) that cross-attends the encoder's BEV and
agent tokens, as an attention probe would, and its output joins the LM input after PLAN (so the
planning head never sees the question). No tag: a zero token. A departure from DESIGN §4, which
has the LM read tags as text alone.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from model.decoder import DecoderLayer
from model.mllm.prompt import question_tag
from model.world.camera import CAMERAS


def question_tags(questions: list[str]) -> Tensor:
    """[B, 4] float: ``question_tag`` of each question."""
    return torch.tensor([question_tag(q) for q in questions], dtype=torch.float32)


class TagPointer(nn.Module):
    def __init__(self, num_tokens: int, dim: int, out_dim: int, layers: int, heads: int, freqs: int = 8):
        super().__init__()
        self.register_buffer("freqs", (2.0 ** torch.arange(freqs)) * math.pi, persistent=False)
        in_dim = len(CAMERAS) + 4 * freqs
        self.query = nn.Sequential(nn.Linear(in_dim, dim), nn.ReLU(), nn.Linear(dim, dim))
        self.token_pos = nn.Parameter(torch.randn(num_tokens, dim) * 0.02)  # which BEV cell / agent slot
        self.layers = nn.ModuleList(DecoderLayer(dim, heads) for _ in range(layers))
        self.proj = nn.Sequential(nn.Linear(dim, out_dim), nn.LayerNorm(out_dim))

    def features(self, tag: Tensor) -> Tensor:
        """tag [B, 4] -> [B, 6 + 4F]: the camera one-hot and sin/cos of u and v at F frequencies."""
        cam = nn.functional.one_hot(tag[:, 0].long().clamp(0, len(CAMERAS) - 1), len(CAMERAS)).float()
        ang = tag[:, 1:3, None] * self.freqs  # [B, 2, F]
        return torch.cat([cam, ang.sin().flatten(1), ang.cos().flatten(1)], 1)

    def forward(self, tag: Tensor, tokens: Tensor) -> Tensor:
        """tag [B, 4] (``question_tag``), tokens [B, N, C] (BEV cells then agent queries)
        -> [B, 1, out_dim], zero where a question has no tag."""
        q = self.query(self.features(tag)).unsqueeze(1)  # [B, 1, C]
        pos = self.token_pos.unsqueeze(0).expand(tokens.shape[0], -1, -1)
        zero = torch.zeros_like(q)
        for layer in self.layers:
            q = layer(q, zero, tokens, pos)
        present = tag[:, 3].view(-1, 1, 1)
        return self.proj(q) * present
