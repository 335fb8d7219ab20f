"""Step 4's local refinement (``tracker.refine``): it raises the MAP objective, agrees with
Eq. 1's own log c, stays put where it cannot improve, and leaves the filter untouched."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.tracker import TrackerConfig
from hulltrack.tracker.likelihood import ModelLikelihood
from hulltrack.tracker.refine import refine_latent


@pytest.fixture(scope="module")
def obs(small_gpdm):
    g, feats = small_gpdm
    return ModelLikelihood(g.predictor(dtype=torch.float64), dtype=torch.float64), g, feats


def _objective(lik, x, xbar, S, f, prior=1.0):
    dx = x - xbar
    lc = lik.log_c(torch.as_tensor(x[None]), f)[0]
    return lc - 0.5 * prior * dx @ np.linalg.solve(S, dx)


def test_differentiable_eq1_matches_log_c(obs):
    lik, g, feats = obs
    X = np.asarray(g.X)[::5] + 0.1
    x = torch.tensor(X, requires_grad=True)
    lc = lik.log_c_differentiable(x, feats[7])
    np.testing.assert_allclose(lc.detach().numpy(), lik.log_c(torch.as_tensor(X), feats[7]),
                               rtol=1e-10, atol=1e-8)
    lc.sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


@settings(max_examples=15, deadline=None)
@given(frame=st.integers(0, 39), shift=st.floats(0.05, 0.6), seed=st.integers(0, 99))
def test_refinement_raises_the_map_objective(obs, frame, shift, seed):
    """From a mean latent displaced off the frame's training latent, the refined point scores
    at least as high under log c x the particles' Gaussian (never lower: it keeps xbar)."""
    lik, g, feats = obs
    rng = np.random.default_rng(seed)
    X = np.asarray(g.X, dtype=np.float64)
    xbar = X[frame] + shift * rng.normal(size=X.shape[1])
    xs = xbar + 0.2 * rng.normal(size=(50, X.shape[1]))
    W = np.full(50, 1 / 50)
    sigma = 0.1
    out = refine_latent(lik, xs, W, xbar, feats[frame], sigma, steps=10, w_v=0.5, w_o=0.5)
    d = xs - xbar
    S = (W[:, None] * d).T @ d + sigma ** 2 * np.eye(X.shape[1])
    assert _objective(lik, out, xbar, S, feats[frame]) >= (
        _objective(lik, xbar, xbar, S, feats[frame]) - 1e-9)


def test_refinement_moves_towards_the_frame_and_prior_holds_it(obs):
    """A loose prior lets the estimate move to the latent that explains the frame; a tight
    one keeps it near the particles' mean."""
    lik, g, feats = obs
    X = np.asarray(g.X, dtype=np.float64)
    j = 20
    xbar = X[j] + 0.15
    xs = xbar + 0.3 * np.random.default_rng(1).normal(size=(80, X.shape[1]))
    W = np.full(80, 1 / 80)
    loose = refine_latent(lik, xs, W, xbar, feats[j], 0.1, 20, 0.5, 0.5, prior=1e-3)
    tight = refine_latent(lik, xs, W, xbar, feats[j], 0.1, 20, 0.5, 0.5, prior=1e3)
    lc = lambda x: lik.log_c(torch.as_tensor(x[None]), feats[j])[0]
    assert lc(loose) > lc(xbar) + 1.0
    assert np.linalg.norm(tight - xbar) < 0.5 * np.linalg.norm(loose - xbar)


def test_no_steps_no_change(obs):
    lik, g, feats = obs
    xbar = np.asarray(g.X)[3] + 0.2
    out = refine_latent(lik, xbar[None] + 0.0, np.ones(1), xbar, feats[3], 0.1, 0, 0.5, 0.5)
    np.testing.assert_array_equal(out, xbar)


def test_config_rejects_bad_refinement():
    with pytest.raises(ValueError, match="refine"):
        TrackerConfig(refine_steps=-1)
    with pytest.raises(ValueError, match="refine"):
        TrackerConfig(refine_prior=0.0)
