"""The subject-normalized volume descriptor (issue 11 §2): a subject's height and girth
leave it unchanged, which is what lets a bank trained on one subject track another."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.descriptors.volume import (
    SUBJECT_HEIGHT_RANGE,
    norm_kwargs,
    subject_scale,
    volume_descriptor,
)


def _hull(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    body = rng.uniform([-0.2, -0.15, 0.0], [0.2, 0.15, 1.7], size=(3000, 3))
    return body[::3], body


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), s_h=st.floats(0.7, 1.3), s_r=st.floats(0.7, 1.4))
def test_invariant_to_the_subjects_height_and_girth(seed, s_h, s_r):
    """Exactly, with the "extent" rule; the "stature" rule's head column has a radius in
    metres, so a change of girth moves which voxels it holds (its own test below)."""
    surf, body = _hull(seed)
    k = np.array([s_r, s_r, s_h])

    def describe(sf, bd):
        return volume_descriptor(sf, bd, **norm_kwargs("subject",
                                                      subject_scale([(sf, bd)], rule="extent")))

    # equal up to the rounding of the coordinates (9 decimals) before binning
    np.testing.assert_allclose(describe(surf, body), describe(surf * k, body * k), atol=1e-6)


def test_the_metric_descriptor_is_not_invariant():
    surf, body = _hull(0)
    k = np.array([1.2, 1.2, 0.9])
    assert not np.allclose(volume_descriptor(surf * k, body * k), volume_descriptor(surf, body),
                           atol=1e-3)


def test_scale_is_robust_to_one_frame_with_raised_arms():
    """H is a 90th percentile over frames: one taller frame does not move it."""
    frames = [_hull(s) for s in range(20)]
    tall_s, tall_b = frames[0][0].copy(), frames[0][1].copy()
    tall_b[:50, 2] += 0.6
    h0 = subject_scale(frames)[0]
    h1 = subject_scale([(tall_s, tall_b), *frames[1:]])[0]
    assert h1 == pytest.approx(h0, rel=0.02)


def test_norm_kwargs():
    assert norm_kwargs("metric", None) == {}
    kw = norm_kwargs("subject", (1.7, 0.1, 500))
    assert kw["height_range"] == SUBJECT_HEIGHT_RANGE and kw["scale"] == (1.7, 0.1, 500.0)
    with pytest.raises(ValueError, match="needs the subject's scale"):
        norm_kwargs("subject", None)
    with pytest.raises(ValueError, match="unknown volume normalization"):
        norm_kwargs("inches", None)


# ----------------------------------------------------------------- the "stature" rule
VOX = 0.015


def _lattice(lo, hi) -> np.ndarray:
    axes = [np.arange(a, b, VOX) for a, b in zip(lo, hi)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)


def _standing(arm: str | None = None) -> tuple[np.ndarray, np.ndarray]:
    """A lattice body: trunk and legs (1.5 m), a head (up to 1.7 m) on the centre line, and
    an arm: hanging, raised beside the head (up to 2.0 m) or held out to the side."""
    parts = [_lattice((-0.15, -0.1, 0.0), (0.15, 0.1, 1.5)),
             _lattice((-0.06, -0.06, 1.5), (0.06, 0.06, 1.7))]
    if arm == "raised":
        parts.append(_lattice((0.17, -0.03, 1.2), (0.23, 0.03, 2.0)))
    elif arm == "out":
        parts.append(_lattice((0.15, -0.03, 1.3), (0.8, 0.03, 1.36)))
    else:
        parts.append(_lattice((0.17, -0.03, 0.8), (0.23, 0.03, 1.4)))
    body = np.concatenate(parts)
    return body, body


def test_stature_gives_one_subject_one_height_whatever_the_arms_do():
    """A raised arm on most frames lifts the hull's extent (the "subject" rule's H) by the
    arm's 0.3 m, but not the head's top, which the "stature" rule measures."""
    still = [_standing()] * 10
    waving = [_standing("raised")] * 7 + [_standing()] * 3
    for rule, same in (("stature", True), ("extent", False)):
        h_still = subject_scale(still, rule=rule)[0]
        h_wave = subject_scale(waving, rule=rule)[0]
        assert (abs(h_wave - h_still) <= VOX) is same, (rule, h_still, h_wave)
    assert subject_scale(still, rule="stature")[0] == pytest.approx(1.7, abs=2 * VOX)
    assert subject_scale(waving, rule="extent")[0] == pytest.approx(2.0, abs=2 * VOX)


def test_stature_and_extent_agree_on_radius_and_count():
    frames = [_standing("out")] * 4 + [_standing()] * 6
    a, b = subject_scale(frames, rule="stature"), subject_scale(frames, rule="extent")
    assert a[1:] == pytest.approx(b[1:], rel=1e-12)


def test_stature_without_a_head_column_falls_back_to_the_extent():
    """A hull with nothing near its centre line (two separate legs' worth of voxels)."""
    ring = np.concatenate([_lattice((-0.3, -0.05, 0.0), (-0.15, 0.05, 1.2)),
                           _lattice((0.15, -0.05, 0.0), (0.3, 0.05, 1.6))])
    frames = [(ring, ring)] * 3
    assert subject_scale(frames, rule="stature") == subject_scale(frames, rule="extent")


@settings(max_examples=25, deadline=None)
@given(dx=st.floats(-3, 3), dy=st.floats(-3, 3), dz=st.floats(-0.5, 0.5), s_h=st.floats(0.8, 1.2))
def test_stature_descriptor_invariant_to_translation_and_height(dx, dy, dz, s_h):
    frames = [_standing("raised"), _standing(), _standing("out")]
    k, t = np.array([1.0, 1.0, s_h]), np.array([dx, dy, dz])
    moved = [(s * k + t, b * k + t) for s, b in frames]
    kw0 = norm_kwargs("stature", subject_scale(frames, rule="stature"))
    kw1 = norm_kwargs("stature", subject_scale(moved, rule="stature"))
    for (s0, b0), (s1, b1) in zip(frames, moved):
        np.testing.assert_allclose(volume_descriptor(s0, b0, **kw0),
                                   volume_descriptor(s1, b1, **kw1), atol=1e-6)


def test_unknown_scale_rule():
    with pytest.raises(ValueError, match="unknown subject scale rule 'tallest'"):
        subject_scale([_standing()], rule="tallest")
