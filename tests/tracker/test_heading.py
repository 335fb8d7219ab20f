"""The tracked heading (``tracker.heading``, issue 12 §3): the volume descriptor's azimuth
shifts, and a turned subject tracked as well as an unturned one, with its heading."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.descriptors.volume import N_AZIMUTH, VOLUME_DIM, azimuth_shifts, descriptor_images
from hulltrack.tracker import TrackerConfig
from hulltrack.tracker.heading import HeadingSearch
from hulltrack.tracker.smc import track
from tests.tracker.fakes import fake_bank, fake_sequence


@settings(max_examples=40, deadline=None)
@given(st.integers(-80, 80), st.integers(-80, 80), st.integers(0, 2**31 - 1))
def test_azimuth_shifts_compose_and_invert(a, b, seed):
    f = np.random.default_rng(seed).random(VOLUME_DIM)
    ab = azimuth_shifts(azimuth_shifts(f, [a])[0], [b])[0]
    np.testing.assert_array_equal(ab, azimuth_shifts(f, [a + b])[0])
    np.testing.assert_array_equal(azimuth_shifts(ab, [-(a + b)])[0], f)
    # a turn moves bins, never values between the count and the distance images, nor heights
    c0, d0 = descriptor_images(f)
    c1, d1 = descriptor_images(azimuth_shifts(f, [a])[0])
    np.testing.assert_allclose(c1.sum(1), c0.sum(1))
    np.testing.assert_allclose(np.sort(d1, 1), np.sort(d0, 1))
    np.testing.assert_array_equal(c1[:, a % N_AZIMUTH], c0[:, 0])


def test_heading_needs_volume_features():
    with pytest.raises(ValueError, match="volume descriptors"):
        HeadingSearch(lambda f: f, feature_dim=12)


@pytest.fixture(scope="module")
def volume_fake():
    bank = fake_bank(F=VOLUME_DIM)
    F, labels, poses = fake_sequence(bank, [("walk", 30), ("jog", 30)])
    return bank, F, labels, poses


@pytest.mark.parametrize("turn", [0, 9, -14])
def test_a_turned_subject_is_tracked_with_its_heading(volume_fake, turn):
    bank, F, _labels, poses = volume_fake
    turned = np.stack([azimuth_shifts(f, [turn])[0] for f in F])
    cfg = TrackerConfig(n_particles=150, heading="track")
    a = track(bank, F, "M5", cfg, seed=1)
    b = track(bank, turned, "M5", cfg, seed=1)
    # the candidates are the same features in another order: the same track, turned
    np.testing.assert_allclose(b.poses, a.poses, atol=1e-5)
    err = (b.heading - turn * 360.0 / N_AZIMUTH + 180.0) % 360.0 - 180.0
    assert np.all(np.abs(err) < 5.0 + 1e-9), err
    fixed = track(bank, turned, "M5", TrackerConfig(n_particles=150), seed=1)
    assert fixed.heading is None
    if turn:
        assert np.abs(fixed.poses - poses).mean() > 2 * np.abs(b.poses - poses).mean()


def test_a_turning_subject_is_followed(volume_fake):
    """One division every third frame (100 deg/s at 30 fps), within the candidate window."""
    bank, F, _, poses = volume_fake
    turns = np.arange(len(F)) // 3
    turned = np.stack([azimuth_shifts(f, [s])[0] for f, s in zip(F, turns)])
    r = track(bank, turned, "M5", TrackerConfig(n_particles=150, heading="track"), seed=2)
    err = (r.heading - turns * 10.0 + 180.0) % 360.0 - 180.0
    assert np.median(np.abs(err)) < 5.0
    plain = track(bank, F, "M5", TrackerConfig(n_particles=150, heading="track"), seed=2)
    rms = lambda p: float(np.sqrt(np.mean((p - poses) ** 2)))
    assert rms(r.poses) <= 1.1 * rms(plain.poses) + 1e-6
