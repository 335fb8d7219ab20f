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
    surf, body = _hull(seed)
    k = np.array([s_r, s_r, s_h])

    def describe(sf, bd):
        return volume_descriptor(sf, bd, **norm_kwargs("subject", subject_scale([(sf, bd)])))

    # equal up to the rounding of the coordinates (9 decimals) before binning
    np.testing.assert_allclose(describe(surf, body), describe(surf * k, body * k), atol=1e-6)


def test_the_metric_descriptor_is_not_invariant():
    surf, body = _hull(0)
    k = np.array([1.2, 1.2, 0.9])
    assert not np.allclose(volume_descriptor(surf * k, body * k), volume_descriptor(surf, body),
                           atol=1e-3)


def test_scale_is_robust_to_one_frame_with_raised_arms():
    """H is the 90th percentile of hull heights: one taller frame does not move it."""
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
