"""95% bootstrap intervals over scenes (DESIGN §5): scenes are resampled with replacement, each
carrying all of its items, since frames and QA pairs of one scene are not independent."""

from __future__ import annotations

import numpy as np


def scene_bootstrap(
    values: np.ndarray, scenes: np.ndarray, n: int = 1000, seed: int = 0, level: float = 0.95
) -> tuple[float, float, float]:
    """(mean, low, high) of the per-item ``values`` [N] (e.g. 1/0 correctness, or a paired
    difference), resampling the scenes ``scenes`` [N] that the items belong to."""
    values, scenes = np.asarray(values, np.float64), np.asarray(scenes)
    ids, inverse = np.unique(scenes, return_inverse=True)
    sums = np.bincount(inverse, weights=values, minlength=len(ids))
    counts = np.bincount(inverse, minlength=len(ids)).astype(np.float64)
    rng = np.random.default_rng(seed)
    draws = rng.integers(0, len(ids), size=(n, len(ids)))
    stats = sums[draws].sum(1) / np.maximum(counts[draws].sum(1), 1)
    lo, hi = np.quantile(stats, [(1 - level) / 2, (1 + level) / 2])
    return float(values.mean()), float(lo), float(hi)
