"""FeatureNormalizer: standardization, the nearest-neighbour scale for Eq. 1, storage."""

from __future__ import annotations

import json

import numpy as np
import pytest

from hulltrack.descriptors.normalize import VOLUME_GROUPS, FeatureNormalizer, nn_sq_distances


def trajectory(rng, t=300, d=1152):
    """Volume-descriptor-like training frames: a smooth cyclic motion in a few latent
    directions, counts in the tens, distances in metres, some bins never filled."""
    phase = np.linspace(0, 6 * np.pi, t)
    latent = np.column_stack([np.sin(phase), np.cos(phase), np.sin(2 * phase), np.cos(3 * phase)])
    mix = rng.normal(size=(4, d))
    F = latent @ mix + 0.05 * rng.normal(size=(t, d))
    F[:, : d // 2] = 40 + 15 * F[:, : d // 2]
    F[:, d // 2:] = 0.2 + 0.03 * F[:, d // 2:]
    F[:, :10] = 0.0          # bins empty in every training frame
    F[:, d // 2: d // 2 + 10] = 0.0
    return F


def test_round_trip_and_json(rng):
    F = trajectory(rng)
    norm = FeatureNormalizer().fit(F, groups=VOLUME_GROUPS)
    Z = norm.transform(F)
    np.testing.assert_allclose(norm.inverse_transform(Z), F, atol=1e-9)
    state = json.loads(json.dumps(norm.to_dict()))
    again = FeatureNormalizer.from_dict(state, expected_dim=1152)
    np.testing.assert_array_equal(again.transform(F[:5]), norm.transform(F[:5]))


def test_median_nearest_neighbour_distance_is_target(rng):
    F = trajectory(rng)
    for target in (1.0, 4.0):
        norm = FeatureNormalizer(target_nn_sq=target).fit(F, groups=VOLUME_GROUPS)
        nn = nn_sq_distances(norm.transform(F))
        assert np.median(nn) == pytest.approx(target, rel=1e-9)


def test_eq1_neither_underflows_nor_is_flat(rng):
    F = trajectory(rng)
    train, test = F[::2], F[1::2]
    raw = np.exp(-0.5 * ((test[:, None] - train[None]) ** 2).sum(-1))
    assert np.all(raw.max(axis=1) < 1e-100)  # raw features: even the best weight is ~0
    norm = FeatureNormalizer().fit(train, groups=VOLUME_GROUPS)
    Zt, Zs = norm.transform(train), norm.transform(test)
    d2 = ((Zs[:, None] - Zt[None]) ** 2).sum(-1)
    c = np.exp(-0.5 * d2)
    best = c.max(axis=1)
    assert np.all(best > 1e-3)                     # the right neighbour keeps a usable weight
    assert np.median(np.median(c, axis=1) / best) < 1e-3   # a typical frame is much worse
    assert np.all(d2 < 1400)                       # and nothing underflows float64


def test_std_floor_and_constant_dims(rng):
    F = trajectory(rng)
    norm = FeatureNormalizer(floor_frac=0.1).fit(F, groups=VOLUME_GROUPS)
    med_count_std = np.median(F[:, :576].std(0)[F[:, :576].std(0) > 0])
    assert norm.std[0] == pytest.approx(0.1 * med_count_std)
    # a frame with a count in a never-filled bin stays finite and bounded
    x = F[:1].copy()
    x[0, 0] = 3.0
    z = norm.transform(x)
    assert np.all(np.isfinite(z)) and abs(z[0, 0]) < 3.0 / (0.1 * med_count_std) / norm.scale + 1


def test_errors(rng):
    F = trajectory(rng, t=20, d=30)
    norm = FeatureNormalizer().fit(F)
    with pytest.raises(ValueError, match="30"):
        norm.transform(np.zeros((2, 31)))
    with pytest.raises(ValueError, match="expects 1152"):
        FeatureNormalizer.from_dict(norm.to_dict(), expected_dim=1152)
    with pytest.raises(ValueError, match="non-finite"):
        FeatureNormalizer().fit(np.full((3, 4), np.nan))
    with pytest.raises(RuntimeError, match="not fitted"):
        FeatureNormalizer().transform(F)


def test_duplicates_are_not_neighbours():
    F = np.array([[0.0, 0.0], [0.0, 0.0], [3.0, 4.0]])
    np.testing.assert_allclose(nn_sq_distances(F), [25.0, 25.0, 25.0])
