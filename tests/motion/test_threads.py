"""``motion.threads``: torch and BLAS thread counts for a block, restored after."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from threadpoolctl import threadpool_info

from hulltrack.motion.threads import single_threaded, torch_threads


def _blas_threads() -> list[int]:
    return [p["num_threads"] for p in threadpool_info()]


def test_torch_threads_sets_and_restores():
    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
    with pytest.raises(ValueError), torch_threads(0):
        pass


def test_single_threaded_pins_torch_and_blas_and_restores():
    np.linalg.eigh(np.eye(3))  # numpy's BLAS / LAPACK loaded
    torch_before, blas_before = torch.get_num_threads(), _blas_threads()
    with single_threaded():
        assert torch.get_num_threads() == 1
        assert all(n == 1 for n in _blas_threads())
    assert torch.get_num_threads() == torch_before
    assert _blas_threads() == blas_before


def test_single_threaded_gives_the_bits_of_one_thread():
    """The same LAPACK call under ``single_threaded`` twice: the same bits (the experiment's
    in-process steps and its one-thread workers agree through this)."""
    a = np.random.default_rng(0).normal(size=(300, 300))
    a = a @ a.T
    with single_threaded():
        w1, v1 = np.linalg.eigh(a)
    with single_threaded():
        w2, v2 = np.linalg.eigh(a)
    np.testing.assert_array_equal(w1, w2)
    np.testing.assert_array_equal(v1, v2)
