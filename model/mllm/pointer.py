"""The tag pointer: one extra scene token, read where the question's object tag points.

Most perception and prediction questions name an object by a DriveLM tag ``<cK,CAM,u,v>`` (its
camera and pixel). A 7B LM learns to ground those digits from pretraining; our small LM, reading
the tag as digit tokens against question-agnostic Q-former outputs, barely did (class of a tagged
object: +3 points over blind, where a probe of the same encoder tokens gains +28). So the tag's
camera and pixel become a query (Fourier features, an MLP) that cross-attends the encoder's BEV and
agent tokens, as an attention probe would, and its output joins the LM input after PLAN (so the
planning head never sees the question). No tag: a zero token. A departure from DESIGN §4, which
has the LM read tags as text alone.

With ``question_queries`` K > 0 the pointer also reads the question itself, as InstructBLIP's
instruction-aware Q-former does: K more learned queries, and the tag's, are shifted by an MLP of
the question's mean token embedding, so what they gather from the BEV and agent tokens (a count
within a radius, the movers in a region) depends on what is asked. They join the LM input after the
tag's token.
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
    def __init__(
        self, num_tokens: int, dim: int, out_dim: int, layers: int, heads: int, freqs: int = 8,
        question_queries: int = 0,
    ):  # fmt: skip
        super().__init__()
        self.question_queries = question_queries
        self.register_buffer("freqs", (2.0 ** torch.arange(freqs)) * math.pi, persistent=False)
        in_dim = len(CAMERAS) + 4 * freqs
        self.query = nn.Sequential(nn.Linear(in_dim, dim), nn.ReLU(), nn.Linear(dim, dim))
        self.token_pos = nn.Parameter(torch.randn(num_tokens, dim) * 0.02)  # which BEV cell / agent slot
        self.layers = nn.ModuleList(DecoderLayer(dim, heads) for _ in range(layers))
        self.proj = nn.Sequential(nn.Linear(dim, out_dim), nn.LayerNorm(out_dim))
        if question_queries:  # the question arrives as the LM's mean input embedding, width out_dim
            self.asked = nn.Parameter(torch.randn(question_queries, dim) * 0.02)
            self.question = nn.Sequential(nn.Linear(out_dim, dim), nn.ReLU(), nn.Linear(dim, dim))

    def features(self, tag: Tensor) -> Tensor:
        """tag [B, 4] -> [B, 6 + 4F]: the camera one-hot and sin/cos of u and v at F frequencies."""
        cam = nn.functional.one_hot(tag[:, 0].long().clamp(0, len(CAMERAS) - 1), len(CAMERAS)).float()
        ang = tag[:, 1:3, None] * self.freqs  # [B, 2, F]
        return torch.cat([cam, ang.sin().flatten(1), ang.cos().flatten(1)], 1)

    def forward(self, tag: Tensor, tokens: Tensor, question: Tensor | None = None) -> Tensor:
        """tag [B, 4] (``question_tag``), tokens [B, N, C] (BEV cells then agent queries), question
        [B, out_dim] (``MLLM.question_vector``; used with question queries, None: no question)
        -> [B, 1 + K, out_dim]: the tag's token (zero where a question has no tag), then K tokens
        the question steered."""
        b = tokens.shape[0]
        q = self.query(self.features(tag)).unsqueeze(1)  # [B, 1, C]
        if self.question_queries:
            q = torch.cat([q, self.asked.unsqueeze(0).expand(b, -1, -1)], 1)  # [B, 1 + K, C]
            if question is not None:
                q = q + self.question(question).unsqueeze(1)
        pos = self.token_pos.unsqueeze(0).expand(b, -1, -1)
        zero = torch.zeros_like(q)
        for layer in self.layers:
            q = layer(q, zero, tokens, pos)
        out = self.proj(q)
        present = tag[:, 3].view(-1, 1, 1)
        return torch.cat([out[:, :1] * present, out[:, 1:]], 1)
