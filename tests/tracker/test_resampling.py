"""Resampling schemes: properties of every registered scheme (hypothesis), unbiasedness, the
count bounds of systematic / stratified / residual and that they are tight, and the filterpy /
pfilter residual bug."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.tracker.resampling import (
    SCHEMES,
    check_weights,
    counts,
    register,
    residual,
    stratified,
    systematic,
)

W5 = np.array([0.42, 0.005, 0.2, 0.3, 0.075])
_EPS = 1e-9  # the products M * W are rounded

PROPERTY = settings(max_examples=150, deadline=None, database=None)


@st.composite
def weights(draw, max_n: int = 40) -> np.ndarray:
    """Normalized weights (N,), some of them exactly zero, of widely different sizes."""
    raw = draw(st.lists(st.one_of(st.just(0.0), st.floats(1e-6, 1.0), st.floats(1e-12, 1e-6)),
                        min_size=1, max_size=max_n).filter(lambda a: sum(a) > 0))
    a = np.array(raw)
    return a / a.sum()


draws = st.integers(1, 150)
seeds = st.integers(0, 2**32 - 1)


@pytest.mark.parametrize("name", sorted(SCHEMES))
@PROPERTY
@given(W=weights(), M=draws, seed=seeds)
def test_every_scheme_draws_m_sorted_ancestors_of_positive_weight(name, W, M, seed):
    A = SCHEMES[name](W, M, np.random.default_rng(seed))
    assert A.shape == (M,) and A.dtype == np.int64
    assert A.min() >= 0 and A.max() < len(W)
    assert np.all(np.diff(A) >= 0)  # every scheme promises sorted ancestors
    assert np.all(W[A] > 0)  # a particle of zero weight is never drawn
    np.testing.assert_array_equal(A, SCHEMES[name](W, M, np.random.default_rng(seed)))


@pytest.mark.parametrize("scheme,bound", [(systematic, 1), (stratified, 2)])
@PROPERTY
@given(W=weights(), M=draws, seed=seeds)
def test_counts_within_bound_of_m_w(scheme, bound, W, M, seed):
    """Systematic: floor or ceil of M W_n. Stratified, one point per stratum: an interval of
    length M W_n holds its fully covered strata's points plus at most one from each of the
    two strata it cuts, so within 2."""
    c = counts(scheme(W, M, np.random.default_rng(seed)), len(W))
    assert c.sum() == M
    assert np.all(np.abs(c - M * W) < bound + _EPS)


@PROPERTY
@given(W=weights(), M=draws, seed=seeds)
def test_residual_keeps_every_deterministic_copy(W, M, seed):
    c = counts(residual(W, M, np.random.default_rng(seed)), len(W))
    floor = np.floor(M * W)  # the scheme's own deterministic copies
    assert c.sum() == M
    assert np.all(c >= floor) and np.all(c - floor <= M - floor.sum())


def test_count_bounds_are_tight():
    """Stratified and residual counts can be more than 1 from M W_n (systematic never is):
    W = (0.3, 0.4, 0.3), M = 2: both points can fall in particle 1's [0.3, 0.7) (count 2 for
    M W = 0.8); W = (0.4, 0.3, 0.3), M = 2: no deterministic copy, and both multinomial draws
    can pick particle 0 (count 2 for M W = 0.8)."""
    def max_count(scheme, W, n):
        return max(counts(scheme(W, 2, np.random.default_rng(s)), 3)[n] for s in range(200))

    assert max_count(stratified, np.array([0.3, 0.4, 0.3]), 1) == 2
    assert max_count(residual, np.array([0.4, 0.3, 0.3]), 0) == 2
    assert max_count(systematic, np.array([0.3, 0.4, 0.3]), 1) == 1


def test_residual_multiples_of_one_over_m_leave_nothing_to_chance():
    W = np.array([0.5, 0.25, 0.25, 0.0])
    for seed in range(5):
        np.testing.assert_array_equal(residual(W, 8, np.random.default_rng(seed)),
                                      [0, 0, 0, 0, 1, 1, 2, 2])


@PROPERTY
@given(n=st.integers(1, 30), k=st.integers(0, 29), M=draws, seed=seeds)
def test_degenerate_single_particle(n, k, M, seed):
    W = np.zeros(n)
    W[k % n] = 1.0
    for scheme in SCHEMES.values():
        np.testing.assert_array_equal(scheme(W, M, np.random.default_rng(seed)),
                                      np.full(M, k % n))


def _mean_counts(scheme, W, M, draws=4000, seed=0):
    rng = np.random.default_rng(seed)
    tot = np.zeros(len(W))
    for _ in range(draws):
        tot += counts(scheme(W, M, rng), len(W))
    return tot / draws


@pytest.mark.parametrize("name", sorted(SCHEMES))
def test_unbiased(name):
    M = 7
    mean = _mean_counts(SCHEMES[name], W5, M)
    # the standard error of a mean count over 4000 draws is below sqrt(M/4000) < 0.042
    np.testing.assert_allclose(mean, M * W5, atol=0.1)


def _buggy_residual(weights: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """filterpy.monte_carlo.residual_resample as shipped: residual = weights - num_copies."""
    N = len(weights)
    indexes = np.zeros(N, "i")
    num_copies = np.floor(N * np.asarray(weights)).astype(int)
    k = 0
    for i in range(N):
        for _ in range(num_copies[i]):
            indexes[k] = i
            k += 1
    residual_ = weights - num_copies
    residual_ /= sum(residual_)
    cumulative_sum = np.cumsum(residual_)
    cumulative_sum[-1] = 1.0
    indexes[k:N] = np.searchsorted(cumulative_sum, rng.random(N - k))
    return indexes


def test_buggy_residual_is_biased():
    """The weights-minus-copies residual (filterpy, pfilter) misplaces the random draws.

    W = (0.5, 0.3, 0.2), N = 5: floor(N W) = (2, 1, 1), one draw left. The correct residuals
    N W - floor(N W) = (0.5, 0.5, 0) give expected counts (2.5, 1.5, 1.0) = N W; the buggy
    W - floor(N W) = (-1.5, -0.7, -0.8), normalized (0.5, 0.233, 0.267), give
    (2.5, 1.233, 1.267).
    """
    W = np.array([0.5, 0.3, 0.2])
    N = 5
    rng = np.random.default_rng(5)
    draws = 3000
    buggy = np.zeros(3)
    for _ in range(draws):
        # the buggy function resamples N = len(weights) particles: pad with zero weights
        Wp = np.concatenate([W, np.zeros(N - 3)])
        buggy += counts(_buggy_residual(Wp, rng), N)[:3]
    buggy /= draws
    correct = _mean_counts(residual, np.concatenate([W, np.zeros(N - 3)]), N, draws=draws,
                           seed=6)[:3]
    np.testing.assert_allclose(correct, N * W, atol=0.06)
    np.testing.assert_allclose(buggy, [2.5, 1.5 - 0.7 / 3, 1.0 + 0.8 / 3], atol=0.06)
    assert np.max(np.abs(buggy - N * W)) > 0.2


@pytest.mark.parametrize("name", sorted(SCHEMES))
@pytest.mark.parametrize("bad", [[0.5, 0.6], [1.2, -0.2], [np.nan, 1.0], [], [[0.5, 0.5]]])
def test_every_scheme_rejects_unnormalized(name, bad):
    with pytest.raises(ValueError):
        check_weights(np.array(bad))
    with pytest.raises(ValueError):
        SCHEMES[name](np.array(bad), 3, np.random.default_rng(0))


@pytest.mark.parametrize("name", sorted(SCHEMES))
def test_every_scheme_rejects_no_draws(name):
    with pytest.raises(ValueError, match="M must be >= 1"):
        SCHEMES[name](W5, 0, np.random.default_rng(0))


def test_default_draws_and_generator():
    assert all(SCHEMES[n](W5).shape == (5,) for n in SCHEMES)


def test_register_once():
    def systematic(W, M, rng):  # the name of a registered scheme
        return np.zeros(M, np.int64)

    with pytest.raises(ValueError, match="twice"):
        register(systematic)
