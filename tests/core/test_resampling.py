"""Statistical and reference tests of ijpf_drake.core.resampling."""

from __future__ import annotations

import math

import filterpy.monte_carlo.resampling as filterpy_resampling
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ijpf_drake.core import resampling

SCHEMES = sorted(resampling.SCHEMES)


def _weights(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    w = rng.gamma(0.5, size=n)
    w[rng.integers(n)] = 0.0
    return w / w.sum()


def _counts(indices: np.ndarray, n: int) -> np.ndarray:
    return np.bincount(indices, minlength=n)


@pytest.mark.parametrize("name", SCHEMES)
def test_mean_counts_are_n_w_within_a_few_standard_errors(name):
    n, trials = 50, 4000
    w = _weights(n, 1)
    rng = np.random.default_rng(2)
    counts = np.array([_counts(resampling.resample(name, w, rng=rng), n) for _ in range(trials)])
    mean = counts.mean(axis=0)
    # Standard error of the mean count, with a floor for zero-variance entries.
    se = np.maximum(counts.std(axis=0, ddof=1), 1.0 / math.sqrt(trials)) / math.sqrt(trials)
    z = (mean - n * w) / se
    assert np.all(np.abs(z) < 5.0), (name, z.round(2))
    assert counts[:, w == 0.0].sum() == 0


@pytest.mark.parametrize("name", SCHEMES)
def test_output_length_is_m_and_indices_are_valid(name):
    w = _weights(40, 3)
    for m in (1, 7, 40, 123):
        idx = resampling.resample(name, w, m, rng=np.random.default_rng(m))
        assert idx.shape == (m,) and idx.dtype == np.int64
        assert idx.min() >= 0 and idx.max() < 40
        assert np.all(w[idx] > 0)


def test_systematic_counts_lie_between_floor_and_ceil():
    n = 200
    for seed in range(200):
        w = _weights(n, seed)
        c = _counts(resampling.systematic(w, rng=np.random.default_rng(seed)), n)
        assert np.all(c >= np.floor(n * w) - 1e-9) and np.all(c <= np.ceil(n * w) + 1e-9)


def test_stratified_counts_lie_within_one_of_floor_and_ceil():
    # A particle whose CDF interval has length N w covers floor(N w) - 1
    # whole strata at least, and touches ceil(N w) + 1 at most. (The issue's
    # lower bound floor(N w) holds for systematic resampling only: an
    # interval [0.05, 1.95) can miss both strata it overlaps.)
    n = 200
    for seed in range(200):
        w = _weights(n, seed)
        c = _counts(resampling.stratified(w, rng=np.random.default_rng(seed)), n)
        assert np.all(c >= np.floor(n * w) - 1) and np.all(c <= np.ceil(n * w) + 1)


def test_stratified_can_go_below_floor():
    # The counter-example of the test above: with N = 3 and weights
    # (1/60, 38/60, 21/60) particle 1 covers [0.05, 1.95) in stratum units,
    # N w = 1.9, and gets no copy when both overlapping strata draw outside
    # it (probability 0.05 * 0.05).
    w = np.array([1.0, 38.0, 21.0]) / 60.0
    rng = np.random.default_rng(0)
    zero = sum(
        _counts(resampling.stratified(w, rng=rng), 3)[1] == 0 for _ in range(20000)
    )
    assert 20 < zero < 100  # expected 50


def test_residual_counts_include_the_deterministic_copies():
    n = 100
    for seed in range(50):
        w = _weights(n, seed)
        c = _counts(resampling.residual(w, rng=np.random.default_rng(seed)), n)
        assert np.all(c >= np.floor(n * w))
        assert c.sum() == n


def _with_uniforms(function, weights, uniforms):
    """Call a filterpy resampler with its global-random draws replaced by ``uniforms``."""
    original = filterpy_resampling.random

    def fake_random(size=None):
        return uniforms[0] if size is None else uniforms[:size]

    filterpy_resampling.random = fake_random
    try:
        return function(weights)
    finally:
        filterpy_resampling.random = original


@pytest.mark.parametrize("seed", range(20))
def test_stratified_and_systematic_match_filterpy_given_the_same_uniforms(seed):
    n = 300
    w = _weights(n, seed)
    u = np.random.default_rng(seed).random(n)
    ours = resampling.inverse_cdf((np.arange(n) + u) / n, w)
    theirs = _with_uniforms(filterpy_resampling.stratified_resample, w, u)
    np.testing.assert_array_equal(ours, theirs)
    ours = resampling.inverse_cdf((np.arange(n) + u[0]) / n, w)
    theirs = _with_uniforms(filterpy_resampling.systematic_resample, w, u[:1])
    np.testing.assert_array_equal(ours, theirs)


@pytest.mark.parametrize("seed", range(20))
def test_multinomial_inverse_cdf_matches_filterpy_given_the_same_uniforms(seed):
    n = 300
    w = _weights(n, seed)
    u = np.random.default_rng(seed).random(n)
    ours = resampling.inverse_cdf(np.sort(u), w)
    theirs = np.sort(_with_uniforms(filterpy_resampling.multinomial_resample, w, u))
    np.testing.assert_array_equal(ours, theirs)


def _loop_inverse_cdf(sorted_uniforms, weights):
    total = sum(weights)
    out = []
    for u in sorted_uniforms:
        acc, i = 0.0, 0
        while True:
            acc += weights[i] / total
            if u < acc or i == len(weights) - 1:
                break
            i += 1
        out.append(i)
    return np.array(out)


@pytest.mark.parametrize("name", SCHEMES)
def test_every_scheme_matches_a_loop_reference(name, monkeypatch):
    # Record the sorted uniforms each scheme feeds to the primitive and replay
    # them through an obviously correct loop.
    n = 64
    w = _weights(n, 5)
    calls = []
    original = resampling.inverse_cdf

    def spy(sorted_uniforms, weights):
        calls.append((np.array(sorted_uniforms), np.array(weights, dtype=float)))
        return original(sorted_uniforms, weights)

    monkeypatch.setattr(resampling, "inverse_cdf", spy)
    idx = resampling.resample(name, w, rng=np.random.default_rng(9))
    expected = []
    deterministic = np.repeat(np.arange(n), np.floor(n * w).astype(int)) if name == "residual" else []
    expected.extend(deterministic)
    for su, ww in calls:
        expected.extend(_loop_inverse_cdf(su, ww))
    np.testing.assert_array_equal(np.sort(idx), np.sort(np.array(expected, dtype=np.int64)))


def test_inverse_cdf_never_returns_a_zero_weight_particle():
    w = np.array([0.0, 1.0, 0.0, 2.0, 0.0, 0.0])
    u = np.linspace(0.0, np.nextafter(1.0, 0.0), 1001)
    idx = resampling.inverse_cdf(u, w)
    assert set(idx.tolist()) == {1, 3}


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 1e6), min_size=1, max_size=60).filter(lambda x: sum(x) > 0))
def test_effective_sample_size_lies_in_one_to_n(values):
    ess = resampling.effective_sample_size(values)
    assert 1.0 <= ess <= len(values)


def test_effective_sample_size_extremes():
    assert resampling.effective_sample_size(np.ones(10)) == pytest.approx(10.0)
    assert resampling.effective_sample_size([0, 0, 5.0, 0]) == pytest.approx(1.0)


def test_normalise_log_weights_is_log_sum_exp():
    lw = np.array([-1e5, -1e5 - 1.0, -1e5 - 2.0])
    w, log_normaliser = resampling.normalise_log_weights(lw)
    expected = np.exp([0.0, -1.0, -2.0])
    np.testing.assert_allclose(w, expected / expected.sum())
    assert log_normaliser == pytest.approx(-1e5 + math.log(expected.sum()))
    w, _ = resampling.normalise_log_weights([-np.inf, 0.0])
    np.testing.assert_array_equal(w, [0.0, 1.0])


@pytest.mark.parametrize(
    ("log_weights", "message"),
    [
        ([np.nan, 0.0], "NaN"),
        ([np.inf, 0.0], r"\+inf"),
        ([-np.inf, -np.inf], "all -inf"),
        ([], "non-empty 1-D"),
        ([[0.0]], "non-empty 1-D"),
    ],
)
def test_normalise_log_weights_rejects_bad_input(log_weights, message):
    with pytest.raises(ValueError, match=message):
        resampling.normalise_log_weights(log_weights)


@pytest.mark.parametrize("name", SCHEMES)
@pytest.mark.parametrize(
    ("weights", "message"),
    [
        ([0.5, np.nan], "finite"),
        ([0.5, np.inf], "finite"),
        ([0.5, -0.1], "non-negative"),
        ([0.0, 0.0], "positive sum"),
        ([], "non-empty 1-D"),
        ([[0.5, 0.5]], "non-empty 1-D"),
    ],
)
def test_schemes_reject_bad_weights(name, weights, message):
    with pytest.raises(ValueError, match=message):
        resampling.resample(name, weights, rng=np.random.default_rng(0))


@pytest.mark.parametrize("m", [0, -3, 2.5, True])
def test_schemes_reject_bad_m(m):
    with pytest.raises(ValueError, match="m must be a positive integer"):
        resampling.stratified([1.0, 2.0], m, rng=np.random.default_rng(0))


def test_schemes_reject_a_missing_generator():
    with pytest.raises(ValueError, match="numpy.random.Generator"):
        resampling.systematic([1.0, 2.0], rng=np.random.RandomState(0))


def test_unknown_scheme_lists_the_known_ones():
    with pytest.raises(ValueError, match=r"unknown resampling scheme 'bogus'.*multinomial.*stratified"):
        resampling.resample("bogus", [1.0], rng=np.random.default_rng(0))


def test_inverse_cdf_rejects_unsorted_or_out_of_range_uniforms():
    with pytest.raises(ValueError, match="sorted"):
        resampling.inverse_cdf([0.5, 0.2], [1.0, 1.0])
    with pytest.raises(ValueError, match=r"\[0, 1\)"):
        resampling.inverse_cdf([0.5, 1.0], [1.0, 1.0])


def test_same_seed_same_indices():
    w = _weights(100, 0)
    for name in SCHEMES:
        a = resampling.resample(name, w, rng=np.random.default_rng(4))
        b = resampling.resample(name, w, rng=np.random.default_rng(4))
        np.testing.assert_array_equal(a, b)
