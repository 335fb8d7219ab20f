"""The tracked heading (``tracker.heading``, issue 12 §3): the volume descriptor's azimuth
shifts, and a turned subject tracked as well as an unturned one, with its heading."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.descriptors.volume import N_AZIMUTH, VOLUME_DIM, azimuth_shifts, descriptor_images
from hulltrack.tracker import TrackerConfig
from hulltrack.tracker.heading import HeadingSearch, turn_kernel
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


def _turned(F, shifts):
    return np.stack([azimuth_shifts(f, [s])[0] for f, s in zip(F, shifts)])


def _heading_err(heading, shifts):
    return np.abs((heading - np.asarray(shifts) * 360.0 / N_AZIMUTH + 180.0) % 360.0 - 180.0)


def test_a_heading_led_astray_comes_back(volume_fake):
    """CMU 09_12 at world placement: the cut hull of frames 135-157 leads the heading off by
    a few degrees a frame until it is 180 degrees out, and the true heading is back once the
    hull is whole. The observations here drift 10 degrees a frame (inside the window) to 180
    over frames 20-37, then are the truth again: the heading must follow the evidence back
    (a window around the last heading never looks 180 degrees away)."""
    bank, F, _, poses = volume_fake
    shifts = np.zeros(len(F), dtype=int)
    shifts[20:38] = np.arange(1, 19)
    r = track(bank, _turned(F, shifts), "M5", TrackerConfig(n_particles=150, heading="track"),
              seed=3)
    err = _heading_err(r.heading, shifts)
    assert np.all(err[:20] < 5.0), err[:20]
    assert np.all(err[45:] < 5.0), err[45:]  # back within a few frames of the truth's return
    plain = track(bank, F, "M5", TrackerConfig(n_particles=150, heading="track"), seed=3)
    tail = lambda p: float(np.sqrt(np.mean((p[45:] - poses[45:]) ** 2)))
    assert tail(r.poses) <= 1.1 * tail(plain.poses) + 1e-6


@pytest.mark.parametrize("jump", [1e-3, 1e-2])
def test_a_mirrored_start_is_left(volume_fake, jump):
    """The first frames are seen from the back (a front/back mirror chosen by the first
    frame's search of all 36 turns, as CMU 07_01 at treadmill placement did before the
    heading filter: 173 degrees off on every frame): the heading turns to the truth."""
    bank, F, _, _ = volume_fake
    shifts = np.where(np.arange(len(F)) < 5, N_AZIMUTH // 2, 0)
    cfg = TrackerConfig(n_particles=150, heading="track", heading_jump=jump)
    r = track(bank, _turned(F, shifts), "M5", cfg, seed=4)
    err = _heading_err(r.heading, shifts)
    assert np.all(err[:5] < 5.0) and np.all(err[12:] < 5.0), err


def test_frames_without_evidence_keep_the_heading(volume_fake):
    """A re-spread (empty hull) keeps the heading belief: the held heading is reported and
    the track goes on at the true heading (no new search of all 36 turns, which could land
    on the mirror)."""
    bank, F, _, _ = volume_fake
    turned = _turned(F, np.full(len(F), 7))
    turned[25:29] = 0.0  # no evidence
    r = track(bank, turned, "M5", TrackerConfig(n_particles=150, heading="track"), seed=5)
    assert r.respread[25:29].all()
    err = _heading_err(r.heading, np.full(len(F), 7))
    assert np.all(np.isfinite(r.heading)) and np.all(err < 5.0), err
    np.testing.assert_allclose(r.heading[25:29], r.heading[24])


@pytest.mark.parametrize("window, jump", [(0, 0.0), (2, 1e-3), (5, 0.3)])
def test_turn_kernel_closed_form(window, jump):
    k = np.exp(turn_kernel(window, jump))
    d = np.minimum(np.arange(N_AZIMUTH), N_AZIMUTH - np.arange(N_AZIMUTH))
    want = np.where(d <= window, (1 - jump) / (2 * window + 1), 0.0) + jump / N_AZIMUTH
    np.testing.assert_allclose(k, want, rtol=1e-12)
    assert np.isclose(k.sum(), 1.0)


class _CountingModel:
    """A model whose Eq. 1 scores are given (P, S) and counts its calls."""

    def __init__(self, L):
        self.L, self.calls = L, 0
        self.obs = self

    def log_c_candidates(self, x, f, w_v, w_o):
        self.calls += 1
        return self.L[: len(x)]


def test_the_heading_update_reuses_the_particles_scores():
    """One evaluation of Eq. 1 per model and frame serves the particles' weights and the
    heading (no second kernel solve for the selected model)."""
    h = HeadingSearch(lambda f: f, feature_dim=VOLUME_DIM, window=2, jump=1e-3)
    h.candidates(np.random.default_rng(0).random(VOLUME_DIM))
    L = np.full((4, N_AZIMUTH), -50.0)
    L[:, 30] = -1.0  # the hull turned by 30 divisions explains the particles: heading +60
    models = [_CountingModel(L[:3]), _CountingModel(L[3:])]
    x = torch.zeros(4, 2)
    logc = h.log_weight(models, np.array([0, 3, 4]), x)
    np.testing.assert_allclose(logc, -1.0)  # every division is a candidate at the first frame
    assert h.update(logc) == pytest.approx(60.0)
    assert [m.calls for m in models] == [1, 1]


def test_tracking_the_heading_normalizes_only_the_candidates(volume_fake):
    """``track`` with a tracked heading normalizes each frame's turns, never the whole
    sequence's untouched features up front."""
    bank, F, _, _ = volume_fake
    shapes = []
    norm = bank.normalize

    def counting(f):
        shapes.append(np.shape(f))
        return norm(f)

    spy = type(bank)(**{**vars(bank), "normalize": counting})
    track(spy, F[:10], "M5", TrackerConfig(n_particles=50, heading="track"), seed=0)
    assert shapes == [(N_AZIMUTH, VOLUME_DIM)] * 10


def test_the_heading_evidence_is_every_models_by_mass():
    """07_01's start: the selected model (more particles) prefers the mirror a little, the
    other the truth much more. The heading follows the sum over all particles, each weighed
    by its prior (the model mass in log c), not the selected model alone."""
    L = np.full((4, N_AZIMUTH), -30.0)
    L[:3, N_AZIMUTH // 2], L[:3, 0] = -1.0, -3.0  # model 0: the mirror, a little
    L[3, 0], L[3, N_AZIMUTH // 2] = 0.0, -20.0  # model 1: the truth, clearly
    for prior1, want in [(0.0, 0.0), (np.log(0.01), -180.0)]:
        h = HeadingSearch(lambda f: f, feature_dim=VOLUME_DIM)
        h.candidates(np.random.default_rng(0).random(VOLUME_DIM))
        models = [_CountingModel(L[:3]), _CountingModel(L[3:])]
        logc = h.log_weight(models, np.array([0, 3, 4]), torch.zeros(4, 2))
        logc = logc + np.array([0.0, 0.0, 0.0, prior1])
        # sum_i c_i(0) = 3 e^-3 + e^prior1 against sum_i c_i(18) = 3 e^-1 (+ e^-20 e^prior1)
        assert h.update(logc) == pytest.approx(want)
