"""Eq. 1 in log space against closed forms; log-sum-exp normalization; and one contract for
every path of ``ModelLikelihood`` (fused / generic, float32 / float64)."""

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


# ------------------------------------------------------------------------------------------
# the contract of every ModelLikelihood path, checked against Eq. 1 on the float64
# predictor's own mean and variance (``log_likelihood``)


class ModelLikelihoodContract:
    """Subclasses set ``dtype``, ``rtol`` and ``fused`` and build the likelihood in ``make``."""

    dtype: torch.dtype
    rtol: float
    fused: bool

    def make(self, g) -> ModelLikelihood:
        raise NotImplementedError

    @pytest.fixture
    def case(self, small_gpdm):
        g, feats = small_gpdm
        rng = np.random.default_rng(1)
        X = g.X.numpy()
        x = torch.as_tensor(np.concatenate([X[::3] + 0.1 * rng.normal(size=X[::3].shape),
                                            3.0 * rng.normal(size=(10, 3))]), dtype=self.dtype)
        on_span, off_span = feats[7], feats[7] + rng.normal(size=40)
        return SimpleNamespace(g=g, ml=self.make(g), x=x, fs=(on_span, off_span))

    def _reference(self, g, x, f, w_v=0.5, w_o=0.5) -> np.ndarray:
        p64 = g.predictor(dtype=torch.float64)
        mean, var = p64.feature_mean(x.double()), p64.variance(x.double())
        return log_likelihood(var, mean, torch.as_tensor(f), w_v, w_o).numpy()

    def test_path_and_feature_dim(self, case):
        assert case.ml.fused == self.fused and case.ml.feature_dim == 40

    def test_eq1_on_and_off_the_feature_span(self, case):
        for f in case.fs:
            got = case.ml.log_c(case.x, f)
            assert got.dtype == np.float64 and got.shape == (len(case.x),)
            np.testing.assert_allclose(got, self._reference(case.g, case.x, f),
                                       rtol=self.rtol, atol=self.rtol)

    def test_weights_enter_linearly(self, case):
        f = case.fs[1]
        var_term = case.ml.log_c(case.x, f, w_v=1.0, w_o=0.0)
        dist_term = case.ml.log_c(case.x, f, w_v=0.0, w_o=1.0)
        assert np.all(var_term <= self.rtol) and np.all(var_term >= -1.0 - self.rtol)
        np.testing.assert_allclose(case.ml.log_c(case.x, f, w_v=2.0, w_o=0.3),
                                   2.0 * var_term + 0.3 * dist_term,
                                   rtol=10 * self.rtol, atol=10 * self.rtol)
        np.testing.assert_allclose(case.ml.log_c(case.x, f, w_v=2.0, w_o=0.3),
                                   self._reference(case.g, case.x, f, 2.0, 0.3),
                                   rtol=self.rtol, atol=self.rtol)

    def test_frames_do_not_leak(self, case):
        """Each frame's feature gives its own answer, whatever came before."""
        a = case.ml.log_c(case.x, case.fs[0])
        b = case.ml.log_c(case.x, case.fs[1])
        np.testing.assert_array_equal(case.ml.log_c(case.x, case.fs[0].copy()), a)
        np.testing.assert_array_equal(case.ml.log_c(case.x, case.fs[1]), b)

    def test_non_finite_latent_is_minus_inf(self, case):
        x = case.x.clone()
        x[2, 0] = torch.nan
        x[4, 1] = torch.inf
        got = case.ml.log_c(x, case.fs[0])
        assert got[2] == -np.inf and got[4] == -np.inf and not np.isnan(got).any()
        assert np.isfinite(np.delete(got, [2, 4])).all()


class _Fused(ModelLikelihoodContract):
    fused = True

    def make(self, g):
        return ModelLikelihood(g.predictor(dtype=self.dtype), self.dtype)

    def test_rank_at_most_the_samples(self, case):
        assert 1 <= case.ml.rank <= min(case.g.X.shape[0], case.ml.feature_dim)


class _Generic(ModelLikelihoodContract):
    """A predictor without the fields the fused path needs: Eq. 1 from the predicted
    features."""

    fused = False

    def make(self, g):
        pred = g.predictor(dtype=self.dtype)
        return ModelLikelihood(SimpleNamespace(feature_mean=pred.feature_mean,
                                               variance=pred.variance, X=pred.X), self.dtype)


class TestFusedFloat64(_Fused):
    dtype, rtol = torch.float64, 1e-9


class TestFusedFloat32(_Fused):
    dtype, rtol = torch.float32, 2e-4


class TestGenericFloat64(_Generic):
    dtype, rtol = torch.float64, 1e-8


class TestGenericFloat32(_Generic):
    dtype, rtol = torch.float32, 2e-3
