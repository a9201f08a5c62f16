"""Scene-bootstrap intervals and paired differences: what must hold whatever the draws."""

import numpy as np
import pytest

from model.bootstrap import paired_mean, paired_rate, ratio_bootstrap, scene_bootstrap

RNG = np.random.default_rng(3)
SCENES = np.repeat(np.arange(30), 10)  # 30 scenes of 10 frames
L2 = RNG.gamma(2.0, 1.0, len(SCENES)) + SCENES * 0.05  # scenes differ, so intervals have width


def test_identical_methods_differ_by_zero_with_a_zero_width_interval():
    a = L2.copy()
    a[::7] = np.nan  # invalid frames: left out of both
    d = paired_mean(a, a.copy(), SCENES)
    assert d["rel"] == d["low"] == d["high"] == 0.0 and d["a"] == d["b"]
    assert d["a"] == pytest.approx(np.nanmean(a))


def test_a_constant_scaling_is_its_relative_change_on_every_draw():
    d = paired_mean(L2, 0.8 * L2, SCENES)
    assert d["rel"] == pytest.approx(-20.0) and d["low"] == pytest.approx(-20.0)
    assert d["high"] == pytest.approx(-20.0) and d["b"] == pytest.approx(0.8 * d["a"])
    # unpaired, each mean on its own has an interval of real width
    _, lo, hi = ratio_bootstrap(L2, np.ones_like(L2), SCENES)
    assert hi - lo > 0.1


def test_a_paired_difference_is_tighter_than_the_spread_of_either_method():
    noisy = L2 * (1 + 0.1 * RNG.normal(size=len(L2)))  # b tracks a frame by frame
    d = paired_mean(L2, noisy, SCENES)
    assert d["low"] < d["rel"] < d["high"] and d["high"] - d["low"] < 10.0


def test_collision_rate_is_pooled_hits_over_pooled_steps():
    steps = RNG.integers(4, 7, len(SCENES))
    a_hits = (RNG.random(len(SCENES)) < 0.2) * steps // 3
    d = paired_rate(a_hits, steps, 2 * a_hits, steps, SCENES)
    assert d["a"] == pytest.approx(a_hits.sum() / steps.sum())  # pooled, not a mean of frame rates
    assert d["rel"] == pytest.approx(100.0) and d["high"] - d["low"] == pytest.approx(0.0, abs=1e-9)


def test_scene_bootstrap_is_the_mean_of_items():
    values = (RNG.random(len(SCENES)) < 0.6).astype(float)
    mean, lo, hi = scene_bootstrap(values, SCENES)
    assert mean == pytest.approx(values.mean()) and lo < mean < hi
    assert ratio_bootstrap(values, np.ones_like(values), SCENES)[1:] == (lo, hi)
