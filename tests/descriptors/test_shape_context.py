"""Contour sampling and shape contexts (Sec. 5.1): hand computations and invariances."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from hulltrack.descriptors.shape_context import (
    EmptySilhouetteWarning,
    contour_points,
    resample_closed,
    shape_contexts,
)

seeds = st.integers(0, 2**32 - 1)

# a body-like silhouette outline (head, arms, legs), in units of a 100 px tall figure
FIGURE = np.array([[45, 0], [55, 0], [57, 10], [53, 14], [75, 18], [80, 45], [74, 46],
                   [68, 24], [64, 50], [66, 100], [56, 100], [50, 58], [44, 100], [34, 100],
                   [36, 50], [32, 24], [26, 46], [20, 45], [25, 18], [47, 14], [43, 10]], float)


def figure_mask(scale=2.0, offset=(30, 20), size=(480, 640)):
    m = np.zeros(size, np.uint8)
    pts = np.round(FIGURE * scale + offset).astype(np.int32)
    cv2.fillPoly(m, [pts], 1)
    return m.astype(bool)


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


def star_polygon(seed: int, m: int) -> np.ndarray:
    """A simple (non-self-intersecting) closed polygon of m vertices: random radii at sorted
    random angles around a random centre."""
    rng = np.random.default_rng(seed)
    ang = np.sort(rng.uniform(0, 2 * np.pi, m))
    r = rng.uniform(1.0, 10.0, m)
    return rng.uniform(-50, 50, 2) + np.column_stack([r * np.cos(ang), r * np.sin(ang)])


@settings(max_examples=40, deadline=None)
@given(seed=seeds, m=st.integers(3, 40), n=st.integers(2, 300))
def test_resample_closed_is_evenly_spaced_along_the_curve(seed, m, n):
    curve = star_polygon(seed, m)
    q = resample_closed(curve, n)
    assert q.shape == (n, 2)
    np.testing.assert_array_equal(q[0], curve[0])  # starts at the first vertex
    # every point lies on the closed polyline, at arc length k * total / n
    a, b = curve, np.roll(curve, -1, axis=0)
    seg = np.linalg.norm(b - a, axis=1)
    start = np.concatenate([[0.0], np.cumsum(seg)[:-1]])
    d = b - a
    tt = np.clip(((q[:, None] - a[None]) * d[None]).sum(-1) / (seg**2)[None], 0, 1)
    off = np.linalg.norm(q[:, None] - (a[None] + tt[..., None] * d[None]), axis=-1)
    on = off < 1e-9 * max(1.0, seg.sum())
    assert on.any(axis=1).all()
    arc = np.where(on, start[None] + tt * seg[None], np.inf)
    want = np.arange(n) * seg.sum() / n
    np.testing.assert_allclose(np.abs(arc - want[:, None]).min(axis=1), 0.0,
                               atol=1e-9 * seg.sum())


@settings(max_examples=30, deadline=None)
@given(seed=seeds, t=arrays(np.float64, 2, elements=st.floats(-1e3, 1e3)))
def test_resample_closed_commutes_with_translation(seed, t):
    curve = star_polygon(seed, 12)
    np.testing.assert_allclose(resample_closed(curve + t, 50), resample_closed(curve, 50) + t,
                               atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(seed=seeds, k=st.integers(-20, 20))
def test_shape_contexts_exact_under_power_of_two_scaling(seed, k):
    # radii are relative to the mean pairwise distance: scaling by 2^k (exact in floats)
    # leaves every context unchanged, bit for bit
    p = np.random.default_rng(seed).uniform(-100, 100, (60, 2))
    sc = shape_contexts(p)
    np.testing.assert_array_equal(shape_contexts(p * 2.0**k), sc)
    assert np.all(sc.sum(axis=1) <= len(p) - 1)


@settings(max_examples=30, deadline=None)
@given(seed=seeds, quarter=st.integers(1, 3))
def test_rotation_by_90_degrees_shifts_the_orientation_bins_by_3(seed, quarter):
    p = np.random.default_rng(seed).uniform(-100, 100, (60, 2))
    q = p.copy()
    for _ in range(quarter):
        q = np.column_stack([-q[:, 1], q[:, 0]])  # +90 degrees, exact
    a = shape_contexts(p).reshape(60, 5, 12)
    b = shape_contexts(q).reshape(60, 5, 12)
    np.testing.assert_array_equal(np.roll(a, 3 * quarter, axis=2), b)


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
