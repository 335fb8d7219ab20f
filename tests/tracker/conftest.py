"""Fixtures of the tracker's tests: the fake circle bank and a walk -> jog -> walk sequence."""

from __future__ import annotations

import pytest

from tests.tracker.fakes import fake_bank, fake_sequence


@pytest.fixture(scope="module")
def fake():
    bank = fake_bank()
    F, labels, poses = fake_sequence(bank, [("walk", 40), ("jog", 40), ("walk", 40)])
    return bank, F, labels, poses


@pytest.fixture(scope="session")
def small_gpdm():
    """A small GPDM (40 frames, d = 3) with 40-D full-rank standardized features, and them."""
    import numpy as np

    from hulltrack.motion.gpdm import GPDMConfig, fit_gpdm

    rng = np.random.default_rng(0)
    t = np.linspace(0, 4 * np.pi, 40)
    poses = np.stack([np.sin(t + 0.2 * j) for j in range(51)], 1) * 0.3
    feats = np.concatenate([poses @ rng.normal(size=(51, 20)),
                            0.05 * rng.normal(size=(40, 20))], 1)  # full rank, 40-D
    feats = (feats - feats.mean(0)) / feats.std(0)
    g, _ = fit_gpdm([poses], [feats], GPDMConfig(max_iter=5, latent_dim=3))
    return g, feats
