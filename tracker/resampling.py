"""Resampling schemes as pure functions of normalized weights: ``A = scheme(W, M, rng)``.

Each scheme takes normalized weights ``W`` (N,) (non-negative, summing to one) and returns
``A`` (M,) int64 ancestor indices into the N particles, sorted, so that particle ``n`` is
copied ``count(A == n)`` times, with expectation ``M * W[n]`` (all four schemes are unbiased).
The shape follows N. Chopin's *particles* package: the scheme knows nothing of the model, and
every scheme is registered once, by ``register``, which also runs the checks every scheme
shares (the weights, M, the generator), so that the schemes' bodies hold only their draws.

``systematic`` is the default of the tracker (Condensation step 2 of NOTES.md, "resample in
proportion to c_{t-1}"): it has the lowest variance of the four and copies particle ``n``
either ``floor(M W_n)`` or ``ceil(M W_n)`` times. ``stratified`` keeps every count within 2 of
``M W_n`` (one point per stratum; an interval of length W_n can catch a point from each of
two partly covered strata), ``residual`` at least ``floor(M W_n)``.

``residual`` is the correct residual scheme: ``floor(M W_n)`` deterministic copies, then the
remaining ``R = M - sum floor(M W_n)`` draws made multinomially from the residuals
``M W_n - floor(M W_n)``. filterpy and pfilter ship a wrong variant whose residuals are
``W_n - floor(M W_n)`` (weights minus copies): they go negative for every particle that got a
copy, and the scheme is then biased (tests/tracker/test_resampling.py shows the difference).
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np

__all__ = [
    "SCHEMES",
    "Scheme",
    "check_weights",
    "counts",
    "multinomial",
    "register",
    "residual",
    "stratified",
    "systematic",
]

_SUM_TOL = 1e-6

Scheme = Callable[..., np.ndarray]
"""``scheme(W, M=None, rng=None) -> (M,) int64 sorted ancestors``."""

SCHEMES: dict[str, Scheme] = {}
"""The registered schemes by name (filled by ``register``)."""


def check_weights(W: np.ndarray) -> np.ndarray:
    """Validate normalized weights and return them as float64 (N,).

    Raises
    ------
    ValueError
        When W is not 1-D, is empty, holds a negative or non-finite entry, or does not sum to
        one within 1e-6 (normalize first, e.g. ``tracker.likelihood.normalize_log_weights``).
    """
    W = np.asarray(W, dtype=np.float64)
    if W.ndim != 1 or W.size == 0:
        raise ValueError(f"weights must be a non-empty 1-D array, got shape {W.shape}")
    if not np.all(np.isfinite(W)):
        raise ValueError(f"weights hold {np.count_nonzero(~np.isfinite(W))} non-finite entries")
    if np.any(W < 0):
        raise ValueError(f"weights hold negative entries (min {W.min():.3g})")
    s = W.sum()
    if abs(s - 1.0) > _SUM_TOL:
        raise ValueError(f"weights must sum to 1, got {s:.9g}")
    return W


def _check_draws(M: int | None, n: int) -> int:
    M = n if M is None else int(M)
    if M < 1:
        raise ValueError(f"number of draws M must be >= 1, got {M}")
    return M


def register(body: Callable[[np.ndarray, int, np.random.Generator], np.ndarray]) -> Scheme:
    """Register ``body(W, M, rng)`` in ``SCHEMES`` under its name, as a scheme
    ``scheme(W, M=None, rng=None)``.

    The scheme checks what every scheme needs before ``body`` runs, so ``body`` receives
    float64 normalized weights (``check_weights``), ``M >= 1`` draws (default ``len(W)``) and a
    Generator (default ``default_rng()``: pass one for reproducible draws).
    """
    @functools.wraps(body)
    def scheme(W: np.ndarray, M: int | None = None,
               rng: np.random.Generator | None = None) -> np.ndarray:
        W = check_weights(W)
        M = _check_draws(M, len(W))
        rng = np.random.default_rng() if rng is None else rng
        return body(W, M, rng)

    if body.__name__ in SCHEMES:
        raise ValueError(f"resampling scheme {body.__name__!r} registered twice")
    SCHEMES[body.__name__] = scheme
    return scheme


def _inverse_cdf(W: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Indices n with cumsum(W)[n-1] <= u < cumsum(W)[n], for sorted or unsorted u in [0, 1)."""
    cdf = np.cumsum(W)
    cdf[-1] = 1.0  # rounding: the last cumulative weight may fall short of 1 by an ulp
    # side="right": a particle of zero weight (cdf flat) is never chosen
    return np.minimum(np.searchsorted(cdf, u, side="right"), len(W) - 1).astype(np.int64)


@register
def systematic(W: np.ndarray, M: int, rng: np.random.Generator) -> np.ndarray:
    """Systematic resampling: one uniform offset, M evenly spaced points ``(u + k) / M``.

    Parameters
    ----------
    W : (N,) normalized weights.
    M : number of draws (default N).
    rng : numpy Generator.

    Returns
    -------
    (M,) int64 ancestor indices, sorted.
    """
    u = (rng.random() + np.arange(M)) / M
    return _inverse_cdf(W, u)


@register
def stratified(W: np.ndarray, M: int, rng: np.random.Generator) -> np.ndarray:
    """Stratified resampling: one uniform in each of the M strata ``[k/M, (k+1)/M)``
    (sorted ancestors)."""
    u = (rng.random(M) + np.arange(M)) / M
    return _inverse_cdf(W, u)


@register
def multinomial(W: np.ndarray, M: int, rng: np.random.Generator) -> np.ndarray:
    """Multinomial resampling: M independent draws from W (sorted ancestors)."""
    return _inverse_cdf(W, np.sort(rng.random(M)))


@register
def residual(W: np.ndarray, M: int, rng: np.random.Generator) -> np.ndarray:
    """Residual resampling, the correct scheme (sorted ancestors).

    ``floor(M W_n)`` copies of each particle deterministically, then ``R = M - sum_n
    floor(M W_n)`` multinomial draws from the residuals ``M W_n - floor(M W_n)`` (normalized by
    R). Not filterpy's / pfilter's ``W_n - floor(M W_n)``.
    """
    MW = M * W
    copies = np.floor(MW).astype(np.int64)
    det = np.repeat(np.arange(len(W), dtype=np.int64), copies)
    R = M - int(copies.sum())
    if R <= 0:
        return det
    res = MW - copies
    res = res / res.sum()
    return np.sort(np.concatenate([det, _inverse_cdf(res, rng.random(R))]))


def counts(A: np.ndarray, N: int) -> np.ndarray:
    """(N,) number of copies of each particle in the ancestor array A."""
    return np.bincount(np.asarray(A, dtype=np.int64), minlength=N)
