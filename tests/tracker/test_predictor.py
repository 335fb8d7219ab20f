"""One contract for every ``tracker.protocols.Predictor`` the filter is given: the GPDM's
frozen predictors in float32 and float64 (motion.gpdm), and the tests' fake."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from hulltrack.motion.skeleton import POSE_DIM
from tests.tracker.fakes import fake_bank


class PredictorContract:
    """Subclasses set ``dtype`` and ``rtol`` and give ``make() -> (predictor, X (N, d),
    reference float64 predictor)``."""

    dtype: torch.dtype
    rtol: float

    @pytest.fixture
    def setup(self, small_gpdm):
        return self.make(small_gpdm)

    def make(self, small_gpdm):
        raise NotImplementedError

    @staticmethod
    def _points(X: np.ndarray, dtype) -> torch.Tensor:
        rng = np.random.default_rng(2)
        near = X[::4] + 0.05 * rng.normal(size=X[::4].shape)
        return torch.as_tensor(np.concatenate([X[:3], near]), dtype=dtype)

    def test_shapes_and_dtype(self, setup):
        pred, X, _ = setup
        x = self._points(X, self.dtype)
        P, d = x.shape
        for name, shape in (("dynamics_mean", (P, d)), ("variance", (P,)),
                            ("pose_mean", (P, POSE_DIM))):
            out = getattr(pred, name)(x)
            assert tuple(out.shape) == shape and out.dtype == self.dtype, name
            assert torch.isfinite(out).all(), name
        fm = pred.feature_mean(x)
        assert fm.ndim == 2 and fm.shape[0] == P and fm.dtype == self.dtype

    def test_variance_in_unit_interval_and_grows_away_from_data(self, setup):
        pred, X, _ = setup
        x = self._points(X, self.dtype)
        v = pred.variance(x).double().numpy()
        assert np.all(v >= 0.0) and np.all(v <= 1.0)
        far = torch.as_tensor(X[:5] + 100.0, dtype=self.dtype)
        v_far = pred.variance(far).double().numpy()
        np.testing.assert_allclose(v_far, 1.0, atol=1e-6)
        assert pred.variance(torch.as_tensor(X[:5], dtype=self.dtype)).max() < v_far.min()

    def test_batched_equals_one_by_one(self, setup):
        pred, X, _ = setup
        x = self._points(X, self.dtype)
        for name in ("dynamics_mean", "variance", "feature_mean", "pose_mean"):
            fn = getattr(pred, name)
            whole = fn(x).double().numpy()
            rows = np.concatenate([fn(x[i:i + 1]).double().numpy() for i in range(len(x))])
            np.testing.assert_allclose(whole, rows, rtol=self.rtol, atol=self.rtol, err_msg=name)

    def test_agrees_with_float64(self, setup):
        pred, X, ref = setup
        x = self._points(X, self.dtype)
        for name in ("dynamics_mean", "variance", "feature_mean", "pose_mean"):
            got = getattr(pred, name)(x).double().numpy()
            want = getattr(ref, name)(x.double()).numpy()
            scale = max(float(np.abs(want).max()), 1.0)
            np.testing.assert_allclose(got, want, rtol=self.rtol, atol=self.rtol * scale,
                                       err_msg=name)


class _GPDM(PredictorContract):
    def make(self, small_gpdm):
        g, _ = small_gpdm
        return g.predictor(self.dtype), g.X.numpy(), g.predictor(torch.float64)


class TestGPDMPredictorFloat64(_GPDM):
    dtype, rtol = torch.float64, 1e-10


class TestGPDMPredictorFloat32(_GPDM):
    dtype, rtol = torch.float32, 1e-4


class TestFakePredictor(PredictorContract):
    """The circle fake of the filter's tests keeps the same contract (its variance goes
    through torch.cdist, whose batched float32 path expands the squares: ~4e-5)."""

    dtype, rtol = torch.float32, 1e-4

    def make(self, small_gpdm):
        g = fake_bank().models[0].gpdm
        return g.predictor(self.dtype), g.X, g.predictor(torch.float64)
