"""The torch-free sampler (``model.mllm.sampling``): greedy, temperature, top-k, top-p, seeds."""

import numpy as np

from model.mllm.sampling import Sampling, next_token

LOGITS = np.log(np.array([0.5, 0.3, 0.15, 0.05]))


def draws(s: Sampling, n: int = 4000) -> np.ndarray:
    rng = np.random.default_rng(s.seed)
    return np.bincount([next_token(LOGITS, s, rng) for _ in range(n)], minlength=4) / n


def test_greedy_and_its_limits_take_the_argmax():
    rng = np.random.default_rng(0)
    assert next_token(LOGITS, Sampling(), rng) == 0
    assert {next_token(LOGITS, Sampling(temperature=1.0, top_k=1), rng) for _ in range(50)} == {0}
    assert {next_token(LOGITS, Sampling(temperature=1.0, top_p=0.1), rng) for _ in range(50)} == {0}


def test_temperature_one_samples_the_softmax():
    freq = draws(Sampling(temperature=1.0, seed=1))
    assert np.abs(freq - np.exp(LOGITS)).max() < 0.03


def test_top_k_and_top_p_cut_the_tail_and_renormalise():
    k2 = draws(Sampling(temperature=1.0, top_k=2, seed=2))
    assert k2[2:].sum() == 0 and abs(k2[0] - 0.5 / 0.8) < 0.03
    p = draws(Sampling(temperature=1.0, top_p=0.75, seed=3))  # 0.5 + 0.3 reaches 0.75: two tokens kept
    assert p[2:].sum() == 0 and abs(p[0] - 0.5 / 0.8) < 0.03


def test_low_temperature_sharpens_and_a_seed_repeats():
    assert draws(Sampling(temperature=0.2, seed=4))[0] > 0.9
    s = Sampling(temperature=1.0, seed=5)
    assert np.array_equal(draws(s, 200), draws(s, 200))
    assert not np.array_equal(draws(s, 200), draws(Sampling(temperature=1.0, seed=6), 200))
