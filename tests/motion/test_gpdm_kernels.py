"""Kernels of the GPDM against hand computations (GPyTorch's RBF test style)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from hulltrack.motion.gpdm.kernels import (
    LinearKernel,
    RBFKernel,
    RBFLinearKernel,
    gram,
    squared_distances,
)

X1 = torch.tensor([[0.0, 0.0], [1.0, 0.0]], dtype=torch.float64)
X2 = torch.tensor([[0.0, 1.0], [2.0, 2.0], [1.0, 0.0]], dtype=torch.float64)
# |x1_i - x2_j|^2 by hand
SQ = [[1.0, 8.0, 1.0], [2.0, 5.0, 0.0]]


def test_squared_distances_by_hand():
    np.testing.assert_allclose(squared_distances(X1, X2).numpy(), SQ, atol=1e-14)


def test_rbf_by_hand():
    k = RBFKernel.create(variance=2.0, lengthscale=0.5)
    # 2 * exp(-d2 / (2 * 0.25)) = 2 * exp(-2 d2)
    expected = [[2 * math.exp(-2 * d) for d in row] for row in SQ]
    np.testing.assert_allclose(k(X1, X2).numpy(), expected, rtol=1e-13)
    np.testing.assert_allclose(k.diag(X1).numpy(), [2.0, 2.0])
    assert float(k.variance) == pytest.approx(2.0) and float(k.lengthscale) == pytest.approx(0.5)


def test_linear_and_sum_by_hand():
    lin = LinearKernel(torch.tensor(math.log(3.0), dtype=torch.float64))
    dots = [[0.0, 0.0, 0.0], [0.0, 2.0, 1.0]]
    np.testing.assert_allclose(lin(X1, X2).numpy(), 3.0 * np.array(dots), atol=1e-14)
    np.testing.assert_allclose(lin.diag(X2).numpy(), [3.0, 24.0, 3.0])
    s = RBFLinearKernel.from_logs(torch.tensor(0.0, dtype=torch.float64),
                                  torch.tensor(0.0, dtype=torch.float64),
                                  torch.tensor(math.log(3.0), dtype=torch.float64))
    expected = np.exp(-0.5 * np.array(SQ)) + 3.0 * np.array(dots)
    np.testing.assert_allclose(s(X1, X2).numpy(), expected, rtol=1e-13)
    np.testing.assert_allclose(s.diag(X2).numpy(), 1.0 + np.array([3.0, 24.0, 3.0]))


def test_gram_adds_noise_and_jitter_on_the_diagonal():
    k = RBFKernel.create(1.0, 1.0)
    K = gram(k, X2, noise_variance=0.1, jitter=1e-6)
    np.testing.assert_allclose(K.numpy(), k(X2, X2).numpy() + (0.1 + 1e-6) * np.eye(3), rtol=1e-14)
    assert torch.equal(K, K.T)


def test_kernels_follow_the_input_dtype():
    k = RBFKernel.create(1.5, 0.7)
    out32 = k(X1.float(), X2.float())
    assert out32.dtype == torch.float32
    np.testing.assert_allclose(out32.numpy(), k(X1, X2).numpy(), rtol=1e-6)


def test_rbf_gradient_wrt_log_parameters():
    ll = torch.tensor(math.log(0.8), dtype=torch.float64, requires_grad=True)
    lv = torch.tensor(math.log(1.3), dtype=torch.float64, requires_grad=True)
    torch.autograd.gradcheck(lambda a, b: RBFKernel(a, b)(X1, X2), (lv, ll))
