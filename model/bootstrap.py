"""95% bootstrap intervals over scenes (DESIGN §5): scenes are resampled with replacement, each
carrying all of its items, since frames and QA pairs of one scene are not independent.

Every statistic here is a ratio of pooled sums (a mean is sum / count, a collision rate is hits /
counted steps), recomputed on each draw; a paired comparison uses the same draws for both
methods, so what the two share (the scenes drawn) cancels out of their difference.
"""

from __future__ import annotations

import numpy as np

DRAWS, SEED, LEVEL = 1000, 0, 0.95


def _scene_sums(scenes: np.ndarray, *per_item: np.ndarray) -> list[np.ndarray]:
    """Per-scene sums [S] of each per-item array [N], scenes in sorted order."""
    _, inverse = np.unique(np.asarray(scenes), return_inverse=True)
    return [np.bincount(inverse, weights=np.asarray(v, np.float64)) for v in per_item]


def _draws(n_scenes: int, n: int, seed: int) -> np.ndarray:
    """[n, S] scene indices, each row one resample of the S scenes with replacement."""
    return np.random.default_rng(seed).integers(0, n_scenes, size=(n, n_scenes))


def _interval(stats: np.ndarray, level: float) -> tuple[float, float]:
    """The central ``level`` interval of the draws' statistics; a draw whose denominator is zero
    (a resample that holds none of the counted items, or a relative change from zero) is NaN or
    infinite and left out."""
    stats = np.where(np.isfinite(stats), stats, np.nan)
    if np.isnan(stats).all():  # no draw holds a counted item (e.g. a 0 / 0 share)
        return float("nan"), float("nan")
    lo, hi = np.nanquantile(stats, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def ratio_bootstrap(
    num: np.ndarray, den: np.ndarray, scenes: np.ndarray, n: int = DRAWS, seed: int = SEED, level=LEVEL
) -> tuple[float, float, float]:
    """(sum(num) / sum(den), low, high): num, den, scenes [N], one entry per item (frame)."""
    s_num, s_den = _scene_sums(scenes, num, den)
    d = _draws(len(s_num), n, seed)
    with np.errstate(invalid="ignore", divide="ignore"):
        stats = s_num[d].sum(1) / s_den[d].sum(1)
        point = s_num.sum() / s_den.sum()
    return (float(point), *_interval(stats, level))


def scene_bootstrap(
    values: np.ndarray, scenes: np.ndarray, n: int = DRAWS, seed: int = SEED, level: float = LEVEL
) -> tuple[float, float, float]:
    """(mean, low, high) of the per-item ``values`` [N] (e.g. 1/0 correctness, or a paired
    difference), resampling the scenes ``scenes`` [N] that the items belong to."""
    values = np.asarray(values, np.float64)
    _, lo, hi = ratio_bootstrap(values, np.ones_like(values), scenes, n, seed, level)
    return float(values.mean()), lo, hi


def paired_ratio(
    a: tuple[np.ndarray, np.ndarray],
    b: tuple[np.ndarray, np.ndarray],
    scenes: np.ndarray,
    n: int = DRAWS,
    seed: int = SEED,
    level: float = LEVEL,
) -> dict[str, float]:
    """Method b against method a on the same items: a, b = (num [N], den [N]), scenes [N].

    Returns {"a", "b": the pooled ratios, "rel": 100 * (b / a - 1) in %, "low", "high": its
    interval}, each draw's ratio of resampled ratios, both methods on the same scene draw.
    """
    a_num, a_den, b_num, b_den = _scene_sums(scenes, *a, *b)
    d = _draws(len(a_num), n, seed)
    with np.errstate(invalid="ignore", divide="ignore"):
        ra, rb = a_num.sum() / a_den.sum(), b_num.sum() / b_den.sum()
        stats = 100.0 * ((b_num[d].sum(1) / b_den[d].sum(1)) / (a_num[d].sum(1) / a_den[d].sum(1)) - 1.0)
        rel = 100.0 * (rb / ra - 1.0)
    lo, hi = _interval(stats, level)
    return {"a": float(ra), "b": float(rb), "rel": float(rel), "low": lo, "high": hi}


def mean_terms(values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) of a mean over the items that have a value: values [N] with NaN for none."""
    v = np.asarray(values, np.float64)
    ok = ~np.isnan(v)
    return np.where(ok, v, 0.0), ok.astype(np.float64)


def paired_mean(a: np.ndarray, b: np.ndarray, scenes: np.ndarray, **kw) -> dict[str, float]:
    """``paired_ratio`` of two per-frame means: a, b [N] (NaN where a frame has no value; the
    same frames in both, as validity is the ground truth's)."""
    return paired_ratio(mean_terms(a), mean_terms(b), scenes, **kw)


def paired_rate(
    a_hits: np.ndarray, a_steps: np.ndarray, b_hits: np.ndarray, b_steps: np.ndarray, scenes, **kw
) -> dict[str, float]:
    """``paired_ratio`` of two pooled rates, e.g. collisions: hits and counted steps per frame [N]."""
    return paired_ratio((a_hits, a_steps), (b_hits, b_steps), scenes, **kw)
