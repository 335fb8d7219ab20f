"""Resampling schemes: unbiasedness, the systematic floor/ceil property, residual's
deterministic part, and the filterpy / pfilter residual bug."""

from __future__ import annotations

import numpy as np
import pytest

from hulltrack.tracker.resampling import (
    SCHEMES,
    check_weights,
    counts,
    multinomial,
    residual,
    stratified,
    systematic,
)

W5 = np.array([0.42, 0.005, 0.2, 0.3, 0.075])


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


def _mean_counts(scheme, W, M, draws=4000, seed=0):
    rng = np.random.default_rng(seed)
    tot = np.zeros(len(W))
    for _ in range(draws):
        tot += counts(scheme(W, M, rng), len(W))
    return tot / draws


@pytest.mark.parametrize("name", sorted(SCHEMES))
def test_unbiased(name):
    scheme = SCHEMES[name]
    M = 7
    mean = _mean_counts(scheme, W5, M)
    # the standard error of a mean count over 4000 draws is below sqrt(M/4000) < 0.042
    np.testing.assert_allclose(mean, M * W5, atol=0.1)


@pytest.mark.parametrize("name", sorted(SCHEMES))
def test_shape_dtype_range(name):
    A = SCHEMES[name](W5, 11, np.random.default_rng(1))
    assert A.shape == (11,) and A.dtype == np.int64
    assert A.min() >= 0 and A.max() < len(W5)


@pytest.mark.parametrize("name", sorted(SCHEMES))
def test_zero_weight_never_drawn(name):
    W = np.array([0.0, 0.5, 0.0, 0.5, 0.0])
    rng = np.random.default_rng(2)
    for _ in range(200):
        A = SCHEMES[name](W, 9, rng)
        assert set(np.unique(A)) <= {1, 3}


def test_systematic_floor_ceil():
    rng = np.random.default_rng(3)
    for _ in range(300):
        W = rng.dirichlet(np.full(40, 0.3))
        M = int(rng.integers(1, 120))
        c = counts(systematic(W, M, rng), len(W))
        assert c.sum() == M
        assert np.all(c >= np.floor(M * W) - 1e-9) and np.all(c <= np.ceil(M * W) + 1e-9)


def test_residual_deterministic_part():
    rng = np.random.default_rng(4)
    for _ in range(200):
        W = rng.dirichlet(np.ones(25))
        M = int(rng.integers(1, 100))
        c = counts(residual(W, M, rng), len(W))
        assert c.sum() == M
        assert np.all(c >= np.floor(M * W))  # every deterministic copy is there
    # weights that are multiples of 1/M leave nothing to chance
    W = np.array([0.5, 0.25, 0.25, 0.0])
    for seed in range(5):
        np.testing.assert_array_equal(residual(W, 8, np.random.default_rng(seed)),
                                      [0, 0, 0, 0, 1, 1, 2, 2])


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


def test_deterministic_given_seed():
    for scheme in SCHEMES.values():
        a = scheme(W5, 50, np.random.default_rng(9))
        b = scheme(W5, 50, np.random.default_rng(9))
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("bad", [[0.5, 0.6], [1.2, -0.2], [np.nan, 1.0], [], [[0.5, 0.5]]])
def test_rejects_unnormalized(bad):
    with pytest.raises(ValueError):
        check_weights(np.array(bad))
    with pytest.raises(ValueError):
        systematic(np.array(bad), 3, np.random.default_rng(0))


def test_degenerate_single_particle():
    W = np.array([0.0, 1.0, 0.0])
    for scheme in (systematic, stratified, multinomial, residual):
        np.testing.assert_array_equal(scheme(W, 6, np.random.default_rng(0)), np.ones(6))
