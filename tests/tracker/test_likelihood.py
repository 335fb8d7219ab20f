"""Eq. 1 in log space against closed forms; log-sum-exp normalization."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch

from hulltrack.tracker.likelihood import (
    ModelLikelihood,
    log_likelihood,
    log_sum_exp,
    normalize_log_weights,
    observation_ok,
)


def test_eq1_closed_form():
    var = np.array([0.0, 1.0, 2.0])
    fp = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 4.0]])
    fo = np.array([0.0, 0.0])
    logc = log_likelihood(var, fp, fo).numpy()
    # -0.5 * var - 0.5 * |f|^2 : 0, -0.5 - 0.5, -1 - 12.5
    np.testing.assert_allclose(logc, [0.0, -1.0, -13.5])
    # other weights
    logc = log_likelihood(var, fp, fo, w_v=2.0, w_o=0.1).numpy()
    np.testing.assert_allclose(logc, [0.0, -2.1, -6.5])


def test_matches_exp_product_float32_batched():
    rng = np.random.default_rng(0)
    P, F = 300, 1152
    fp = rng.normal(size=(P, F)).astype(np.float32) * 0.05
    fo = rng.normal(size=F).astype(np.float32) * 0.05
    var = rng.uniform(0, 1, P).astype(np.float32)
    logc = log_likelihood(torch.from_numpy(var), torch.from_numpy(fp), torch.from_numpy(fo))
    assert logc.dtype == torch.float32 and logc.shape == (P,)
    ref = -0.5 * var.astype(np.float64) - 0.5 * ((fp.astype(np.float64) - fo) ** 2).sum(1)
    np.testing.assert_allclose(logc.numpy(), ref, rtol=1e-5)
    # the likelihood itself, where it does not underflow
    np.testing.assert_allclose(np.exp(logc.numpy()), np.exp(ref), rtol=1e-4)


def test_non_finite_prediction_is_minus_inf():
    fp = np.array([[np.nan, 0.0], [0.0, 0.0], [np.inf, 1.0]])
    logc = log_likelihood(np.zeros(3), fp, np.zeros(2)).numpy()
    assert logc[0] == -np.inf and logc[2] == -np.inf and logc[1] == 0.0
    assert not np.isnan(logc).any()


def test_shapes_rejected():
    with pytest.raises(ValueError):
        log_likelihood(np.zeros(2), np.zeros((3, 4)), np.zeros(4))
    with pytest.raises(ValueError):
        log_likelihood(np.zeros(3), np.zeros((3, 4)), np.zeros(5))
    with pytest.raises(ValueError):
        log_likelihood(np.zeros(3), np.zeros(4), np.zeros(4))


def test_normalize_huge_distances():
    # raw exp would underflow to 0 for every particle; log-sum-exp recovers the weights
    logc = np.array([-5000.0, -5001.0, -5003.0, -np.inf])
    W, logz = normalize_log_weights(logc)
    e = np.exp([0.0, -1.0, -3.0])
    np.testing.assert_allclose(W[:3], e / e.sum())
    assert W[3] == 0.0 and abs(W.sum() - 1) < 1e-12
    np.testing.assert_allclose(logz, -5000.0 + np.log(e.sum()))
    assert log_sum_exp(logc) == pytest.approx(logz)


def test_normalize_all_vanished():
    W, logz = normalize_log_weights(np.array([-np.inf, np.nan, -np.inf]))
    assert W is None and logz == -np.inf
    assert normalize_log_weights(np.array([]))[0] is None


def test_observation_ok():
    assert observation_ok(np.array([0.0, 1.0]))
    assert not observation_ok(np.zeros(5))
    assert not observation_ok(np.array([1.0, np.nan]))
    assert not observation_ok(np.array([np.inf, 1.0]))


@pytest.fixture(scope="module")
def small_gpdm():
    from hulltrack.motion.gpdm import GPDMConfig, fit_gpdm

    rng = np.random.default_rng(0)
    t = np.linspace(0, 4 * np.pi, 40)
    poses = np.stack([np.sin(t + 0.2 * j) for j in range(51)], 1) * 0.3
    feats = np.concatenate([poses @ rng.normal(size=(51, 20)),
                            0.05 * rng.normal(size=(40, 20))], 1)  # full rank, 40-D
    feats = (feats - feats.mean(0)) / feats.std(0)
    g, _ = fit_gpdm([poses], [feats], GPDMConfig(max_iter=5, latent_dim=3))
    return g, feats


@pytest.mark.parametrize("dtype,rtol", [(torch.float64, 1e-9), (torch.float32, 2e-4)])
def test_model_likelihood_fused_matches_predictor(small_gpdm, dtype, rtol):
    """The low-rank distance equals Eq. 1 on the predictor's own mean and variance."""
    g, feats = small_gpdm
    pred = g.predictor(dtype=dtype)
    ml = ModelLikelihood(pred, dtype)
    assert ml.fused and ml.rank <= 40 and ml.feature_dim == 40
    rng = np.random.default_rng(1)
    X = g.X.numpy()
    x = torch.as_tensor(np.concatenate([X[::3] + 0.1 * rng.normal(size=X[::3].shape),
                                        3.0 * rng.normal(size=(10, 3))]), dtype=dtype)
    p64 = g.predictor(dtype=torch.float64)
    mean, var = p64.feature_mean(x.double()), p64.variance(x.double())
    for f in (feats[7], feats[7] + rng.normal(size=40)):  # on and off the feature span
        ref = log_likelihood(var, mean, torch.as_tensor(f)).numpy()
        got = ml.log_c(x, f)
        assert got.dtype == np.float64
        np.testing.assert_allclose(got, ref, rtol=rtol, atol=rtol)
        # the generic path gives the same
        generic = ModelLikelihood(SimpleNamespace(feature_mean=pred.feature_mean,
                                                  variance=pred.variance, X=pred.X), dtype)
        assert not generic.fused
        np.testing.assert_allclose(generic.log_c(x, f), ref, rtol=10 * rtol, atol=10 * rtol)
