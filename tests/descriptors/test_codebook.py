"""Shape-context codebook and bag-of-features (Sec. 5.1)."""

from __future__ import annotations

import json
import warnings

import cv2
import numpy as np
import pytest

from hulltrack.descriptors.codebook import Codebook, CodebookSizeError
from hulltrack.descriptors.shape_context import (
    contour_points,
    shape_context_feature,
    shape_contexts,
)

from .test_shape_context import figure_mask


def training_contexts(n_frames=6):
    out = []
    for s in np.linspace(1.5, 3.0, n_frames):
        out.append(shape_contexts(contour_points(figure_mask(s))))
        m = np.zeros((480, 640), np.uint8)
        cv2.ellipse(m, (300, 240), (int(30 * s), int(60 * s)), 10 * s, 0, 360, 1, -1)
        out.append(shape_contexts(contour_points(m.astype(bool))))
    return np.stack(out)


@pytest.fixture(scope="module")
def contexts():
    return training_contexts()


def test_same_seed_same_codebook(contexts):
    a = Codebook.fit(contexts, k=20, seed=3)
    b = Codebook.fit(contexts, k=20, seed=3)
    c = Codebook.fit(contexts, k=20, seed=4)
    np.testing.assert_array_equal(a.words, b.words)
    assert not np.array_equal(a.words, c.words)
    assert a.words.shape == (20, 60)


def test_feature_is_vote_counts(contexts):
    cb = Codebook.fit(contexts, k=20, seed=0)
    f = cb.feature(contexts[0])
    assert f.shape == (20,) and f.sum() == 200
    # each context votes for its nearest word: check against a brute-force assignment
    d = ((contexts[0][:, None, :] - cb.words[None]) ** 2).sum(-1)
    np.testing.assert_array_equal(f, np.bincount(d.argmin(1), minlength=20))
    # a word of the codebook is its own nearest word
    assert cb.feature(cb.words[5:6])[5] == 1


def test_round_trip_and_size_errors(contexts):
    cb = Codebook.fit(contexts, k=20, seed=0)
    again = Codebook.from_dict(json.loads(json.dumps(cb.to_dict())), expected_k=20)
    np.testing.assert_array_equal(again.feature(contexts[1]), cb.feature(contexts[1]))
    with pytest.raises(CodebookSizeError, match="expects 100"):
        Codebook.from_dict(cb.to_dict(), expected_k=100)
    with pytest.raises(CodebookSizeError, match="expects 100"):
        cb.require(100)
    with pytest.raises(CodebookSizeError, match="60"):
        cb.feature(np.zeros((200, 48)))
    with pytest.raises(ValueError, match="k = 100"):
        Codebook.fit(contexts[:1, :50], k=100)


def test_empty_silhouette_gives_zero_feature(contexts):
    cb = Codebook.fit(contexts, k=20, seed=0)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        f = shape_context_feature(np.zeros((50, 50), bool), cb, frame=4)
    assert any("empty silhouette" in str(x.message) for x in w)
    assert f.shape == (20,) and not np.any(f)


def test_bof_translation_and_scale(contexts):
    cb = Codebook.fit(contexts, k=20, seed=0)
    f0 = shape_context_feature(figure_mask(2.0), cb)
    f1 = shape_context_feature(figure_mask(2.0, offset=(200, 100)), cb)
    f2 = shape_context_feature(figure_mask(3.7, offset=(5, 5)), cb)
    m = np.zeros((480, 640), np.uint8)
    cv2.ellipse(m, (300, 240), (70, 120), 0, 0, 360, 1, -1)
    fe = shape_context_feature(m.astype(bool), cb)
    np.testing.assert_array_equal(f0, f1)
    assert np.abs(f2 - f0).sum() < 0.5 * np.abs(fe - f0).sum()
