"""Cylindrical volume descriptor (Sec. 5.1): invariances, closed forms, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy import ndimage

from hulltrack.descriptors.volume import (
    EmptyHullWarning,
    descriptor_images,
    volume_descriptor,
    volume_descriptors,
)

VOX = 0.02
seeds = st.integers(0, 2**32 - 1)


def blob(rng, n=3000):
    """A lumpy body-like voxel set (centres on a VOX lattice) and its surface voxels."""
    shape = (40, 40, 90)
    g = np.indices(shape).reshape(3, -1).T
    c = np.array([20, 20, 45])
    # an ellipsoidal trunk plus a few random bumps
    r = (((g - c) / [12, 8, 40]) ** 2).sum(1)
    occ = (r <= 1.0).reshape(shape)
    for _ in range(6):
        b = rng.integers([6, 6, 6], [34, 34, 84])
        occ |= (((g - b) ** 2).sum(1) <= rng.integers(9, 40)).reshape(shape)
    surf = occ & ~ndimage.binary_erosion(occ, border_value=0)
    body = (np.argwhere(occ) + 0.5) * VOX
    return (np.argwhere(surf) + 0.5) * VOX, body


def test_layout_by_hand():
    # centre line at the body median (0, 0), floor-relative height from the lowest body voxel
    body = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.3]])
    surf = np.array([[0.0, 0.5, 1.0],     # azimuth 90 deg -> division 9; h 1.0 m -> 7
                     [-0.2, -0.2, 0.05],  # azimuth 225 deg -> 22; h -> 0
                     [-0.4, -0.4, 0.06]])
    f = volume_descriptor(surf, body)
    counts, dist = descriptor_images(f)
    assert f.shape == (1152,) and f.dtype == np.float64
    assert counts[7, 9] == 1 and dist[7, 9] == pytest.approx(0.5)
    assert counts[0, 22] == 2
    assert dist[0, 22] == pytest.approx((np.hypot(0.2, 0.2) + np.hypot(0.4, 0.4)) / 2)
    assert counts.sum() == 3
    # empty bins: count 0, distance 0
    assert np.count_nonzero(dist) == 2


@settings(max_examples=25, deadline=None)
@example(seed=0, steps=np.array([13, -7, 101]))
@given(seed=seeds, steps=arrays(np.int64, 3, elements=st.integers(-500, 500)))
def test_exact_invariance_to_whole_voxel_translations(seed, steps):
    surf, body = blob(np.random.default_rng(seed))
    t = VOX * steps
    np.testing.assert_array_equal(volume_descriptor(surf + t, body + t),
                                  volume_descriptor(surf, body))


@settings(max_examples=25, deadline=None)
@example(seed=0, t=np.array([0.37, -1.234, 0.5]))
@example(seed=0, t=np.array([1e3 / 7, 2.0 / 3, -0.1]))
@given(seed=seeds, t=arrays(np.float64, 3, elements=st.floats(-1000.0, 1000.0)))
def test_exact_invariance_to_any_translation(seed, t):
    # the 1 nm snap makes even sub-voxel translations exact (module docstring)
    surf, body = blob(np.random.default_rng(seed))
    np.testing.assert_array_equal(volume_descriptor(surf + t, body + t),
                                  volume_descriptor(surf, body))


@settings(max_examples=36, deadline=None)
@example(seed=0, k=1)
@example(seed=0, k=35)
@given(seed=seeds, k=st.integers(0, 35))
def test_rotation_by_k_times_10_degrees_shifts_the_azimuth_bins_by_k(seed, k):
    # point-symmetric set about the centre line (so the component-wise median stays on it),
    # azimuths at division centres: a rotation by k x 10 deg moves every point k divisions
    rng = np.random.default_rng(seed)
    m = rng.integers(0, 36, 400)
    r = rng.uniform(0.05, 0.6, 400)
    z = rng.uniform(0.0, 2.0, 400)
    az = np.radians(5.0 + 10.0 * np.concatenate([m, m + 18]))
    r, z = np.concatenate([r, r]), np.concatenate([z, z])
    centre = rng.uniform(-2.0, 2.0, 2)
    z[0] = 0.0  # the floor anchor (lowest body voxel) is part of the set
    pts = np.column_stack([centre[0] + r * np.cos(az), centre[1] + r * np.sin(az), z])
    a = np.radians(10.0 * k)
    rot = np.column_stack([centre[0] + r * np.cos(az + a), centre[1] + r * np.sin(az + a), z])
    c0, d0 = descriptor_images(volume_descriptor(pts, pts))
    c1, d1 = descriptor_images(volume_descriptor(rot, rot))
    np.testing.assert_array_equal(np.roll(c0, k, axis=1), c1)
    np.testing.assert_allclose(np.roll(d0, k, axis=1), d1, atol=1e-12)


def test_cylinder_mean_distance_is_radius():
    # a voxelized solid cylinder; its side wall (a 2-D boundary per slice) as the surface
    radius, vox = 0.3, 0.01
    n = int(np.ceil(radius / vox)) + 2
    ij = np.indices((2 * n, 2 * n)).reshape(2, -1).T
    xy = (ij - n + 0.5) * vox
    disk = (np.hypot(xy[:, 0], xy[:, 1]) <= radius).reshape(2 * n, 2 * n)
    ring = disk & ~ndimage.binary_erosion(disk, border_value=0)
    zs = (np.arange(160) + 0.5) * vox
    def stack(mask):
        p = xy[mask.ravel()]
        return np.column_stack([np.tile(p, (len(zs), 1)), np.repeat(zs, len(p))])
    surf, body = stack(ring), stack(disk)
    f = volume_descriptor(surf + [1.0, 2.0, 0.0], body + [1.0, 2.0, 0.0], height_range=None)
    counts, dist = descriptor_images(f)
    assert np.all(counts > 0)                      # every bin filled
    assert np.all(np.abs(dist - radius) < vox)     # within a voxel of r
    assert abs(dist.mean() - radius) < vox / 2
    assert counts.sum() == len(surf)


@settings(max_examples=20, deadline=None)
@given(seed=seeds, above=arrays(np.float64, (3, 3), elements=st.floats(0.0, 5.0)))
def test_counts_sum_to_surface_voxels(seed, above):
    surf, body = blob(np.random.default_rng(seed))
    # some voxels above the 2.2 m range: clipped into the top division, still counted
    high = above + [0.0, 0.0, body[:, 2].min() + 2.2]
    surf = np.vstack([surf, high])
    f = volume_descriptor(surf, body)
    counts, dist = descriptor_images(f)
    assert counts.sum() == len(surf)
    assert counts[-1].sum() >= 3
    assert np.all(np.isfinite(f)) and np.all(dist >= 0)


def test_floor_anchor(rng):
    surf, body = blob(rng)
    lift = np.array([0.0, 0.0, 0.3])
    f = volume_descriptor(surf, body, floor=0.0)
    g = volume_descriptor(surf + lift, body + lift, floor=0.0)
    c0, _ = descriptor_images(f)
    c1, _ = descriptor_images(g)
    # lifted by 0.3 m (over two height divisions) the body moves up in the feature
    assert not np.array_equal(c0, c1)
    assert c1[:2].sum() == 0 and c0.sum() == c1.sum()
    np.testing.assert_array_equal(volume_descriptor(surf + lift, body + lift, floor=0.3), f)


def test_empty_hull_gives_zeros_and_warning():
    with pytest.warns(EmptyHullWarning, match="frame 7"):
        f = volume_descriptor(np.zeros((0, 3)), np.zeros((0, 3)), frame=7)
    assert f.shape == (1152,) and not np.any(f)


def test_batched_matches_single(rng):
    s1, b1 = blob(rng)
    s2, b2 = blob(rng)
    F = volume_descriptors([(s1, b1), (s2, b2)])
    np.testing.assert_array_equal(F[1], volume_descriptor(s2, b2))
    assert F.shape == (2, 1152)


def test_bad_input_is_a_clear_error():
    with pytest.raises(ValueError, match="surface_pts"):
        volume_descriptor(np.zeros((5, 2)), None)
    with pytest.raises(ValueError, match="non-finite"):
        volume_descriptor(np.full((5, 3), np.nan), None)
