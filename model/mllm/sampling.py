"""How an answer is sampled, torch-free (the service samples with it, from ONNX Runtime's logits):
greedy, or temperature with top-k and top-p from a seeded numpy generator. ``generate.py`` samples
the same way in PyTorch; greedy tokens agree exactly (tested), sampled ones follow each library's
own random stream."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Sampling:
    max_new_tokens: int = 64
    temperature: float = 0.0  # 0: greedy
    top_p: float = 1.0
    top_k: int = 0  # 0: no top-k cut
    seed: int | None = None
    stop: tuple[str, ...] = ()
    ignore_eos: bool = False  # benchmarks: always generate max_new_tokens


def next_token(logits: np.ndarray, s: Sampling, rng: np.random.Generator) -> int:
    """logits [V] -> the next token id."""
    if s.temperature <= 0:
        return int(np.argmax(logits))
    z = logits.astype(np.float64) / s.temperature
    if 0 < s.top_k < z.size:
        kth = np.partition(z, -s.top_k)[-s.top_k]
        z = np.where(z < kth, -np.inf, z)
    p = np.exp(z - z.max())
    p /= p.sum()
    if s.top_p < 1.0:
        order = np.argsort(-p, kind="stable")
        sorted_p = p[order]
        cut = np.cumsum(sorted_p) - sorted_p >= s.top_p  # keep the smallest head whose mass reaches top_p
        p = np.zeros_like(p)
        p[order[~cut]] = sorted_p[~cut]
        p /= p.sum()
    return int(rng.choice(p.size, p=p))
