"""Contour sampling and shape contexts (Sec. 5.1): hand computations and invariances."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hulltrack.descriptors.shape_context import (
    EmptySilhouetteWarning,
    contour_points,
    radial_edges,
    shape_contexts,
)

# a body-like silhouette outline (head, arms, legs), in units of a 100 px tall figure
FIGURE = np.array([[45, 0], [55, 0], [57, 10], [53, 14], [75, 18], [80, 45], [74, 46],
                   [68, 24], [64, 50], [66, 100], [56, 100], [50, 58], [44, 100], [34, 100],
                   [36, 50], [32, 24], [26, 46], [20, 45], [25, 18], [47, 14], [43, 10]], float)


def figure_mask(scale=2.0, offset=(30, 20), size=(480, 640)):
    m = np.zeros(size, np.uint8)
    pts = np.round(FIGURE * scale + offset).astype(np.int32)
    cv2.fillPoly(m, [pts], 1)
    return m.astype(bool)


def test_radial_edges_are_belongie():
    np.testing.assert_allclose(radial_edges(), [0.125, 0.2176376, 0.3789291, 0.6597540,
                                                1.1486984, 2.0], rtol=1e-6)


def test_square_contexts_by_hand():
    # corners of a square of side 10 rotated by 20 degrees (no angle on a bin edge).
    # mean pairwise distance s (2 + sqrt 2) / 3: sides at r = 0.879 (radius bin 3),
    # diagonals at r = 1.243 (bin 4).
    a = np.radians(20)
    u, v = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
    p = 10 * np.array([0 * u, u, u + v, v]) + [100.0, 50.0]
    sc = shape_contexts(p)
    assert sc.shape == (4, 60)
    # (radius bin, orientation bin) of the other three corners, angles in degrees:
    expected = {
        0: [(3, 0), (3, 3), (4, 2)],      # to P1 20, to P3 110, to P2 65
        1: [(3, 6), (3, 3), (4, 5)],      # to P0 200, to P2 110, to P3 155
        2: [(3, 9), (3, 6), (4, 8)],      # to P1 290, to P3 200, to P0 245
        3: [(3, 9), (3, 0), (4, 11)],     # to P0 290, to P2 20, to P1 335
    }
    for i, cells in expected.items():
        want = np.zeros(60)
        for r, o in cells:
            want[r * 12 + o] += 1
        np.testing.assert_array_equal(sc[i], want)


def test_points_outside_the_radial_range_do_not_count():
    # a tight cluster and one far point: the cluster's mutual distances fall below 1/8 of the
    # mean pairwise distance, the far point lies within range
    p = np.array([[0, 0], [0.01, 0], [0, 0.01], [10, 0.0]])
    sc = shape_contexts(p)
    mean = np.mean([np.linalg.norm(p[i] - p[j]) for i in range(4) for j in range(4) if i != j])
    assert 0.01 / mean < 0.125 and 10 / mean < 2.0
    assert sc[0].sum() == 1 and sc[3].sum() == 3


def test_contour_points_rectangle():
    m = np.zeros((60, 80), bool)
    m[10:30, 20:61] = True           # x 20..60, y 10..29
    p = contour_points(m, n=120)
    assert p.shape == (120, 2)
    on_x = np.isclose(p[:, 0], 20) | np.isclose(p[:, 0], 60)
    on_y = np.isclose(p[:, 1], 10) | np.isclose(p[:, 1], 29)
    assert np.all(on_x | on_y)
    assert np.all((p[:, 0] >= 20) & (p[:, 0] <= 60) & (p[:, 1] >= 10) & (p[:, 1] <= 29))
    # evenly spaced by arc length: along a straight side consecutive points are 2(40+19)/120 apart
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    assert np.median(step) == pytest.approx(2 * (40 + 19) / 120)


def test_translation_invariance_exact():
    m = figure_mask()
    shifted = np.roll(np.roll(m, 37, axis=1), 55, axis=0)
    p, q = contour_points(m), contour_points(shifted)
    np.testing.assert_allclose(q - p, np.broadcast_to([37.0, 55.0], p.shape), atol=1e-9)
    np.testing.assert_array_equal(shape_contexts(p), shape_contexts(q))


def _set_distance(c1, c2):
    """Mean over the contexts of c1 of the L1 distance to the nearest context of c2, relative
    to the contexts' total count."""
    d = np.abs(c1[:, None, :] - c2[None, :, :]).sum(-1)
    return d.min(axis=1).mean() / c1.sum(axis=1).mean()


def test_scale_invariance_within_tolerance():
    base = shape_contexts(contour_points(figure_mask(2.0)))
    big = shape_contexts(contour_points(figure_mask(4.5, offset=(10, 5))))
    # a different shape of the same size: an ellipse
    other = np.zeros((480, 640), np.uint8)
    cv2.ellipse(other, (130, 120), (60, 100), 0, 0, 360, 1, -1)
    ell = shape_contexts(contour_points(other.astype(bool)))
    same, diff = _set_distance(big, base), _set_distance(ell, base)
    assert same < 0.15
    assert diff > 2 * same
    # the sizes differ by 2.25x but the context totals agree (radius normalized by size)
    assert abs(big.sum() - base.sum()) / base.sum() < 0.03


def test_empty_silhouette():
    with pytest.warns(EmptySilhouetteWarning, match="cam3"):
        p = contour_points(np.zeros((40, 40), bool), frame="cam3")
    assert p.shape == (200, 2)
    sc = shape_contexts(p)
    assert sc.shape == (200, 60) and not np.any(sc)


def test_largest_blob_is_the_contour():
    m = figure_mask()
    m[400:404, 600:604] = True   # a stray blob
    p = contour_points(m)
    assert p[:, 1].max() < 300
