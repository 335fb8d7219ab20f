"""recon/hull.py on synthetic voxel shapes seen by a small ring rig (256x192).

Silhouettes are made exactly for what the centre-projection hull tests: the pixels hit by a
dense sampling of the shape's surface, plus the pixel (by the hull's own pixel rule) of every
voxel centre inside the shape, then hole-filled. So the true voxels' pixels are foreground by
construction and "the hull contains the true shape" is a theorem the carver must honour.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import cv2
import numpy as np
import open3d as o3d
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy import ndimage
from scipy.spatial.transform import Rotation

from hulltrack.recon.camera import Camera, ring_rig
from hulltrack.recon.hull import (
    Carver,
    Grid,
    carve_open3d,
    open3d_camera,
    open3d_masks,
    set_carver_threads,
    surface_voxels,
    to_open3d,
    visual_hull,
    voxel_pixels,
    voxel_points,
)

SIZE = (256, 192)
SPACING = 0.004  # surface sampling (a pixel is >= 12 mm at the rig's distances)


# ---------------------------------------------------------------------------------------------
# Analytic shapes
# ---------------------------------------------------------------------------------------------


@dataclass
class Sphere:
    c: np.ndarray
    r: float

    def inside(self, P):
        return np.linalg.norm(P - self.c, axis=1) <= self.r

    def surface(self, s=SPACING):
        n = int(np.ceil(4 * np.pi * self.r**2 / s**2))
        i = np.arange(n) + 0.5
        z = 1 - 2 * i / n
        phi = np.pi * (1 + 5**0.5) * i
        rho = np.sqrt(1 - z * z)
        return self.c + self.r * np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])


@dataclass
class Box:
    c: np.ndarray
    half: np.ndarray
    R: np.ndarray  # box axes as columns

    def inside(self, P):
        return np.all(np.abs((P - self.c) @ self.R) <= self.half, axis=1)

    def surface(self, s=SPACING):
        pts = []
        for ax in range(3):
            o = [a for a in range(3) if a != ax]
            g = [np.linspace(-self.half[a], self.half[a], int(2 * self.half[a] / s) + 2) for a in o]
            uu, vv = (x.ravel() for x in np.meshgrid(*g))
            for sign in (-1, 1):
                q = np.zeros((uu.size, 3))
                q[:, o[0]], q[:, o[1]], q[:, ax] = uu, vv, sign * self.half[ax]
                pts.append(q)
        return self.c + np.vstack(pts) @ self.R.T


@dataclass
class Cylinder:
    a: np.ndarray
    b: np.ndarray
    r: float

    def _frame(self):
        d = self.b - self.a
        L = np.linalg.norm(d)
        z = d / L
        x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        return z, x, np.cross(z, x), L

    def inside(self, P):
        z, _, _, L = self._frame()
        q = P - self.a
        t = q @ z
        return (t >= 0) & (t <= L) & (np.linalg.norm(q - np.outer(t, z), axis=1) <= self.r)

    def surface(self, s=SPACING):
        z, x, y, L = self._frame()
        th = np.linspace(0, 2 * np.pi, int(2 * np.pi * self.r / s) + 2)
        h = np.linspace(0, L, int(L / s) + 2)
        T, H = (v.ravel() for v in np.meshgrid(th, h))
        side = self.a + np.outer(H, z) + self.r * (np.outer(np.cos(T), x) + np.outer(np.sin(T), y))
        g = np.linspace(-self.r, self.r, int(2 * self.r / s) + 2)
        gu, gv = (v.ravel() for v in np.meshgrid(g, g))
        keep = gu**2 + gv**2 <= self.r**2
        disk = np.outer(gu[keep], x) + np.outer(gv[keep], y)
        return np.vstack([side, self.a + disk, self.b + disk])


@dataclass
class Union:
    parts: list

    def inside(self, P):
        return np.any([p.inside(P) for p in self.parts], axis=0)

    def surface(self, s=SPACING):
        return np.vstack([p.surface(s) for p in self.parts])


def _rot(z_deg, x_deg):
    return Rotation.from_euler("zx", [z_deg, x_deg], degrees=True).as_matrix()


TORSO = Cylinder(np.array([0.0, 0.0, 0.52]), np.array([0.01, 0.0, 1.28]), 0.15)
ARM = Cylinder(np.array([0.1, 0.0, 1.15]), np.array([0.4, 0.12, 1.02]), 0.06)
ARM2 = Cylinder(np.array([-0.1, 0.02, 1.12]), np.array([-0.38, -0.14, 0.96]), 0.06)
SHAPES = {
    "sphere": Sphere(np.array([0.04, -0.03, 0.92]), 0.3),
    "box": Box(np.array([0.02, 0.03, 0.9]), np.array([0.3, 0.15, 0.38]), _rot(30, 10)),
    "cylinders": Union([TORSO, ARM, ARM2]),
}

GRID = Grid.around((-0.5, -0.5, 0.4), (0.5, 0.5, 1.4), 0.02)  # 50^3, not a multiple of 16
CAMS = ring_rig(8, size=SIZE)


def skewed(cams, share: float = 0.1) -> list[Camera]:
    """The cameras with a skew K[0, 1] = share * fx (a shear of up to ~8 px over the subject
    at 256x192: far more than any projection that dropped it could hide)."""
    out = []
    for c in cams:
        K = c.K.copy()
        K[0, 1] = share * K[0, 0]
        out.append(Camera(c.name, K, c.dist, c.R, c.t, *c.size))
    return out


SKEWED = skewed(CAMS)


_SAMPLES: dict = {}


def silhouette(shape, cam: Camera, grid: Grid = GRID) -> np.ndarray:
    key = (id(shape), id(grid))
    if key not in _SAMPLES:
        X = grid.centers()
        _SAMPLES[key] = (shape, grid, shape.surface(), X[shape.inside(X)])
    _, _, surface, inside = _SAMPLES[key]
    m = np.zeros((cam.height, cam.width), bool)
    uv, depth = cam.project(surface)
    px, py = np.floor(uv + 0.5).astype(int).T
    ok = (depth > 0) & (px >= 0) & (px < cam.width) & (py >= 0) & (py < cam.height)
    m[py[ok], px[ok]] = True
    qx, qy, vis = voxel_pixels(cam, inside)
    m[qy[vis], qx[vis]] = True
    return ndimage.binary_fill_holes(m)


_SIL: dict = {}


def masks_of(name: str, cams=CAMS) -> list[np.ndarray]:
    key = (name, tuple(c.name for c in cams))
    if key not in _SIL:
        _SIL[key] = [silhouette(SHAPES[name], c) for c in cams]
    return _SIL[key]


def truth(name: str, grid: Grid = GRID) -> np.ndarray:
    return SHAPES[name].inside(grid.centers()).reshape(grid.shape)


@pytest.fixture(scope="module")
def carver() -> Carver:
    return Carver(CAMS, GRID)


# ---------------------------------------------------------------------------------------------
# References
# ---------------------------------------------------------------------------------------------


def brute_force(masks, cams, grid, k=0) -> np.ndarray:
    """Table-free centre-projection hull: project every voxel centre in every view."""
    X = grid.centers()
    nbg = np.zeros(len(X), int)
    for cam, m in zip(cams, masks):
        px, py, vis = voxel_pixels(cam, X)
        nbg += vis & ~m[py, px]
    return (nbg <= k).reshape(grid.shape)


def open3d_rule(masks, cams, grid) -> np.ndarray:
    """Open3D's carve_silhouette rule in numpy: a view keeps a voxel when any of its 8 corners
    lands at a bilinearly interpolated mask value > 0, or outside the image
    (keep_voxels_outside_image=True). Full K, no distortion, no depth test, as in Open3D.
    """
    nx, ny, nz = grid.shape
    ax = [grid.origin[a] + np.arange(n + 1) * grid.voxel for a, n in enumerate(grid.shape)]
    X, Y, Z = (c.ravel() for c in np.meshgrid(*ax, indexing="ij"))  # the corner lattice
    keep = np.ones(grid.shape, bool)
    for cam, m in zip(cams, masks):
        f = m.astype(np.float32)
        W, H = cam.width, cam.height
        P = cam.projection_matrix()
        uvw = [P[i, 0] * X + P[i, 1] * Y + P[i, 2] * Z + P[i, 3] for i in range(3)]
        u, v = uvw[0] / uvw[2], uvw[1] / uvw[2]
        within = (u >= 0) & (u <= W - 1) & (v >= 0) & (v <= H - 1)
        ui = np.clip(np.trunc(np.nan_to_num(u)), 0, W - 2).astype(int)
        vi = np.clip(np.trunc(np.nan_to_num(v)), 0, H - 2).astype(int)
        pu, pv = u - ui, v - vi
        val = (f[vi, ui] * (1 - pv) + f[vi + 1, ui] * pv) * (1 - pu) + (
            f[vi, ui + 1] * (1 - pv) + f[vi + 1, ui + 1] * pv
        ) * pu
        ok = (~within | (val > 0)).reshape(nx + 1, ny + 1, nz + 1)
        seen = np.zeros(grid.shape, bool)
        for dx, dy, dz in itertools.product((0, 1), repeat=3):
            seen |= ok[dx : dx + nx, dy : dy + ny, dz : dz + nz]
        keep &= seen
    return keep


# ---------------------------------------------------------------------------------------------
# Grid and projection
# ---------------------------------------------------------------------------------------------


def test_grid_around_and_centers():
    g = Grid.around((-1.0, -1.0, 0.0), (1.0, 1.0, 2.2), 0.015)
    assert g.shape == (134, 134, 147)
    assert np.all(g.bounds_max >= (1.0, 1.0, 2.2))
    assert GRID.shape == (50, 50, 50)  # 1 m / 2 cm exactly: no extra voxel
    c = GRID.centers()
    assert c.shape == (GRID.n_voxels, 3)
    np.testing.assert_allclose(c[0], GRID.origin + 0.01)
    np.testing.assert_allclose(c[-1], GRID.bounds_max - 0.01)
    np.testing.assert_array_equal(voxel_points(np.ones(GRID.shape, bool), GRID), c)
    with pytest.raises(ValueError):
        Grid((0, 0, 0), -1.0, (2, 2, 2))
    with pytest.raises(ValueError):
        Grid.around((0, 0, 0), (0, 1, 1), 0.1)


def test_whole_test_grid_is_seen_by_every_camera():
    for cam in CAMS:
        assert voxel_pixels(cam, GRID.centers())[2].all()


# ---------------------------------------------------------------------------------------------
# The fast backend is exactly the brute-force centre hull
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_fast_equals_brute_force(carver, name):
    masks = masks_of(name)
    for k in (0, 1, 2):
        np.testing.assert_array_equal(carver.carve(masks, k), brute_force(masks, CAMS, GRID, k))


def test_skewed_cameras_every_user_of_the_projection_agrees():
    """A skew K[0, 1] != 0: Camera.project (which made the silhouettes), K [R | t], the
    Carver's tables, voxel_pixels (the brute force) and Open3D's own projection (full K, in
    C++) all agree, and the skew is large enough to matter."""
    shape = SHAPES["cylinders"]
    masks = [silhouette(shape, c) for c in SKEWED]
    X = GRID.centers()[::11]
    for cam in SKEWED:
        h = np.column_stack([X, np.ones(len(X))]) @ cam.projection_matrix().T
        np.testing.assert_allclose(cam.project(X)[0], h[:, :2] / h[:, 2:], atol=1e-8)
    fast = Carver(SKEWED, GRID).carve(masks)
    np.testing.assert_array_equal(fast, brute_force(masks, SKEWED, GRID))
    true = truth("cylinders")
    assert not np.any(true & ~fast)
    o3d_occ = carve_open3d(masks, SKEWED, GRID)
    assert not np.any(fast & ~o3d_occ)
    rule = open3d_rule(masks, SKEWED, GRID)
    assert np.count_nonzero(rule != o3d_occ) <= 1e-4 * rule.size
    # a projection that dropped the skew would carve part of the true shape away
    unskewed = Carver(CAMS, GRID).carve(masks)
    assert np.count_nonzero(true & ~unskewed) > 0.05 * true.sum()


def _blobs(cam: Camera, rng) -> np.ndarray:
    noise = ndimage.gaussian_filter(rng.normal(size=(cam.height, cam.width)), 6)
    return noise > 0.01


def _distorted_rig_with_a_small_camera() -> list[Camera]:
    cams = [Camera(c.name, c.K, (-0.2, 0.05, 0.001, 0.002, 0.0), c.R, c.t, *c.size) for c in CAMS]
    # one camera with a smaller image, cropped 30 px left and 20 px top
    c3 = cams[3]
    K3 = c3.K - [[0, 0, 30], [0, 0, 20], [0, 0, 0]]
    cams[3] = Camera(c3.name, K3, c3.dist, c3.R, c3.t, 196, 152)
    return cams


RANDOM_GRID = Grid.around((-0.7, -0.6, 0.2), (0.6, 0.7, 1.5), 0.031)


@settings(max_examples=8, deadline=None)
@example(seed=5, cell=4, block=4, k=0, skew=0.0)
@example(seed=5, cell=2, block=3, k=1, skew=0.0)
@example(seed=5, cell=1, block=1, k=3, skew=0.0)
@example(seed=5, cell=5, block=2, k=0, skew=0.1)
@given(seed=st.integers(0, 2**16), cell=st.integers(1, 5), block=st.integers(1, 4),
       k=st.integers(0, 3), skew=st.sampled_from([0.0, 0.1]))
def test_fast_equals_brute_force_random_masks_distortion_sizes_and_block_sizes(seed, cell, block,
                                                                              k, skew):
    cams = skewed(_distorted_rig_with_a_small_camera(), skew)
    rng = np.random.default_rng(seed)
    masks = [_blobs(c, rng) for c in cams]
    cv = Carver(cams, RANDOM_GRID, cell=cell, block=block, workers=1)
    np.testing.assert_array_equal(cv.carve(masks, k), brute_force(masks, cams, RANDOM_GRID, k))


def test_fast_equals_brute_force_with_wide_cells():
    # Near cameras and big voxels: a cell spans more image rows than a uint16 offset can hold,
    # so the voxel table falls back to int32.
    rng = np.random.default_rng(7)
    cams = ring_rig(4, radius=1.3, height=1.0, size=(640, 480), hfov_deg=60.0, target=(0, 0, 1))
    masks = [_blobs(c, rng) for c in cams]
    grid = Grid.around((-0.6, -0.6, 0.4), (0.6, 0.6, 1.6), 0.06)
    cv = Carver(cams, grid)
    assert cv._local.dtype == np.int32
    for k in (0, 1):
        np.testing.assert_array_equal(cv.carve(masks, k), brute_force(masks, cams, grid, k))


def test_fast_equals_brute_force_with_unseen_voxels():
    # Cameras inside a large grid: many voxels lie behind a camera or outside its image.
    rng = np.random.default_rng(6)
    cams = ring_rig(5, radius=1.0, height=1.0, size=SIZE, hfov_deg=70.0)
    masks = [_blobs(c, rng) for c in cams]
    grid = Grid.around((-2.0, -2.0, -0.5), (2.0, 2.0, 2.5), 0.07)
    vis = np.array([voxel_pixels(c, grid.centers())[2] for c in cams])
    assert 0.2 < vis.mean() < 0.8
    cv = Carver(cams, grid)
    for k in (0, 1):
        np.testing.assert_array_equal(cv.carve(masks, k), brute_force(masks, cams, grid, k))


# ---------------------------------------------------------------------------------------------
# Properties of the hull
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_hull_contains_true_shape(carver, name):
    occ = carver.carve(masks_of(name))
    true = truth(name)
    assert true.sum() > 1000
    assert not np.any(true & ~occ)


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_excess_shrinks_as_views_are_added(name):
    true = truth(name)
    masks = masks_of(name)
    excess = []
    for views in ([0, 2], [0, 2, 4, 6], list(range(8))):
        cams = [CAMS[i] for i in views]
        occ = Carver(cams, GRID).carve([masks[i] for i in views])
        assert not np.any(true & ~occ)
        excess.append(int(np.count_nonzero(occ & ~true)))
    assert excess[0] > excess[1] > excess[2]
    assert excess[2] < 0.5 * excess[0]


def test_all_background_view_gives_empty_hull(carver):
    masks = list(masks_of("sphere"))
    masks[5] = np.zeros_like(masks[5])
    assert not carver.carve(masks).any()
    # tolerating one bad view: the other 7 views' hull, exactly
    seven = [c for i, c in enumerate(CAMS) if i != 5]
    want = Carver(seven, GRID).carve([m for i, m in enumerate(masks) if i != 5])
    np.testing.assert_array_equal(carver.carve(masks, tolerance=1), want)


def test_views_that_cannot_see_a_voxel_do_not_vote(carver):
    masks = masks_of("sphere")
    ref = carver.carve(masks)
    base = CAMS[0]
    # a camera turned away from the grid, and one whose image lies beside the grid
    away = Camera(
        "away",
        base.K,
        None,
        np.diag([-1.0, 1.0, -1.0]) @ base.R,
        np.diag([-1.0, 1.0, -1.0]) @ base.t,
        *SIZE,
    )
    K2 = base.K.copy()
    K2[0, 2] += 3 * SIZE[0]
    beside = Camera("beside", K2, None, base.R, base.t, *SIZE)
    for extra in (away, beside):
        assert not voxel_pixels(extra, GRID.centers())[2].any()
        occ = Carver([*CAMS, extra], GRID).carve([*masks, np.zeros(SIZE[::-1], bool)])
        np.testing.assert_array_equal(occ, ref)


def test_one_corrupted_view_with_tolerance():
    name = "cylinders"
    masks = list(masks_of(name))
    clean0 = Carver(CAMS, GRID).carve(masks)
    clean1 = Carver(CAMS, GRID).carve(masks, tolerance=1)
    masks[3] = silhouette(Union([TORSO, ARM2]), CAMS[3])  # the arm erased in view 3
    assert masks[3].sum() < masks_of(name)[3].sum()
    cv = Carver(CAMS, GRID)
    arm = ARM.inside(GRID.centers()).reshape(GRID.shape) & ~TORSO.inside(GRID.centers()).reshape(
        GRID.shape
    )
    k0 = cv.carve(masks, tolerance=0)
    assert np.count_nonzero(arm & k0) < 0.5 * arm.sum()  # k = 0 loses most of the arm
    k1 = cv.carve(masks, tolerance=1)
    assert not np.any(truth(name) & ~k1)  # k = 1 keeps all of the shape
    assert not np.any(clean0 & ~k1) and not np.any(k1 & ~clean1)


def test_mask_inputs(carver):
    masks = masks_of("box")
    ref = carver.carve(masks)
    by_name = {c.name: m for c, m in zip(CAMS, masks)}
    np.testing.assert_array_equal(carver.carve(by_name), ref)
    np.testing.assert_array_equal(carver.carve([m.astype(np.uint8) * 255 for m in masks]), ref)
    np.testing.assert_array_equal(visual_hull(masks, CAMS, GRID, carver=carver), ref)
    with pytest.raises(ValueError, match="camera 'cam3'"):
        carver.carve({**by_name, "cam3": np.ones((10, 10), bool)})
    with pytest.raises(ValueError, match="cam7"):
        carver.carve({c.name: by_name[c.name] for c in CAMS[:7]})
    with pytest.raises(ValueError, match="7 silhouettes for 8 cameras"):
        carver.carve(masks[:7])
    with pytest.raises(ValueError, match="tolerance"):
        carver.carve(masks, tolerance=-1)
    assert carver.table_bytes > 0


# ---------------------------------------------------------------------------------------------
# The open3d backend
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_open3d_hull_contains_fast_hull_and_follows_corner_rule(carver, name):
    masks = masks_of(name)
    o3d_occ = carve_open3d(masks, CAMS, GRID)
    fast = carver.carve(masks)
    assert not np.any(fast & ~o3d_occ)  # a superset of the centre hull
    assert o3d_occ.sum() > fast.sum()
    rule = open3d_rule(masks, CAMS, GRID)
    assert np.count_nonzero(rule != o3d_occ) <= 1e-4 * rule.size  # the any-corner rule


def test_open3d_uint8_trap_is_handled(carver):
    masks = masks_of("sphere")
    # the trap itself: a uint8 mask fails Open3D's float check and carves everything away
    nx, ny, nz = GRID.shape
    v = GRID.voxel
    vg = o3d.geometry.VoxelGrid.create_dense(GRID.origin, np.zeros(3), v, nx * v, ny * v, nz * v)
    vg.carve_silhouette(o3d.geometry.Image(masks[0].astype(np.uint8) * 255), open3d_camera(CAMS[0]))
    assert len(vg.get_voxels()) == 0
    a = carve_open3d([m.astype(np.uint8) * 255 for m in masks], CAMS, GRID)
    b = carve_open3d(masks, CAMS, GRID)
    assert a.sum() > 1000
    np.testing.assert_array_equal(a, b)


def test_open3d_refuses_a_tolerance():
    # carve_silhouette keeps no count of rejecting views: a tolerance is refused, not ignored
    masks = masks_of("sphere")
    with pytest.raises(ValueError, match=r"open3d backend has no tolerance \(got 1\).*'fast'"):
        carve_open3d(masks, CAMS, GRID, tolerance=1)
    with pytest.raises(ValueError, match="no tolerance"):
        visual_hull(masks, CAMS, GRID, backend="open3d", tolerance=2)
    np.testing.assert_array_equal(visual_hull(masks, CAMS, GRID, backend="open3d", tolerance=0),
                                  carve_open3d(masks, CAMS, GRID))


def test_open3d_masks_are_undistorted_for_distorted_cameras():
    base = CAMS[0]
    cam = Camera("d", base.K, (-0.5, 0.1, 0.0, 0.0, 0.0), base.R, base.t, *SIZE)
    yy, xx = np.mgrid[0 : SIZE[1], 0 : SIZE[0]]
    ideal = (xx - 200) ** 2 + (yy - 150) ** 2 <= 20**2  # in the ideal pinhole image
    # what the distorted camera sees: each of its pixels shows the ideal pixel it maps to
    pix = np.column_stack([xx.ravel(), yy.ravel()]).astype(np.float64)
    xn = cv2.undistortPoints(pix.reshape(-1, 1, 2), cam.K, cam.dist).reshape(-1, 2)
    ideal_px = np.rint(xn * [cam.K[0, 0], cam.K[1, 1]] + cam.K[:2, 2]).astype(int)
    ok = np.all((ideal_px >= 0) & (ideal_px < SIZE), axis=1)
    seen = np.zeros(len(pix), bool)
    seen[ok] = ideal[ideal_px[ok, 1], ideal_px[ok, 0]]
    seen = seen.reshape(ideal.shape)

    def iou(a, b):
        return np.count_nonzero(a & b) / np.count_nonzero(a | b)

    (img,) = open3d_masks([seen], [cam])
    back = np.asarray(img)
    assert back.dtype == np.float32
    assert iou(back > 0, ideal) > 0.95
    assert iou(seen, ideal) < 0.85  # the distortion is not negligible


def test_open3d_warns_when_the_grid_is_behind_a_camera():
    cams = ring_rig(3, radius=0.3, height=0.9, size=SIZE)  # inside the grid
    masks = [np.ones(SIZE[::-1], bool)] * 3
    with pytest.warns(UserWarning, match=r"behind camera\(s\) cam0, cam1, cam2;"):
        carve_open3d(masks, cams, Grid.around((-0.5, -0.5, 0.4), (0.5, 0.5, 1.4), 0.1))


# ---------------------------------------------------------------------------------------------
# Surface voxels and conversions
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "shape, box",
    [
        ((20, 20, 20), (slice(3, 10), slice(5, 9), slice(2, 17))),  # inside the grid
        ((12, 10, 8), (slice(0, 12), slice(0, 10), slice(0, 8))),  # fills it: border is empty
        ((9, 9, 9), (slice(4, 5), slice(0, 9), slice(2, 4))),  # thin slab on the border
    ],
)
def test_surface_voxels_of_a_box(shape, box):
    occ = np.zeros(shape, bool)
    occ[box] = True
    a, b, c = (s.stop - s.start for s in box)
    want = a * b * c - max(a - 2, 0) * max(b - 2, 0) * max(c - 2, 0)
    surf = surface_voxels(occ)
    assert surf.sum() == want
    assert not np.any(surf & ~occ)


def test_surface_voxels_of_a_hull_are_its_boundary(carver):
    occ = carver.carve(masks_of("sphere"))
    surf = surface_voxels(occ)
    interior = occ & ~surf
    assert interior.sum() > 0 and surf.sum() > 0
    assert not surface_voxels(np.zeros((4, 4, 4), bool)).any()
    # every interior voxel has all six neighbours occupied
    pad = np.pad(occ, 1)
    idx = np.argwhere(interior) + 1
    for d in np.vstack([np.eye(3, dtype=int), -np.eye(3, dtype=int)]):
        assert pad[tuple((idx + d).T)].all()


def test_to_open3d(carver):
    occ = carver.carve(masks_of("box"))
    vg = to_open3d(occ, GRID)
    assert isinstance(vg, o3d.geometry.VoxelGrid)
    assert vg.voxel_size == pytest.approx(GRID.voxel)
    np.testing.assert_allclose(vg.origin, GRID.origin)
    idx = np.array([v.grid_index for v in vg.get_voxels()])
    back = np.zeros(GRID.shape, bool)
    back[tuple(idx.T)] = True
    np.testing.assert_array_equal(back, occ)
    pts = voxel_points(occ, GRID)
    colors = np.clip((pts[:, 2:3] - 0.4) * np.ones((1, 3)), 0, 1)
    vgc = to_open3d(occ, GRID, colors=colors)
    assert vgc.has_colors() and len(vgc.get_voxels()) == occ.sum()
    assert len(to_open3d(np.zeros(GRID.shape, bool), GRID).get_voxels()) == 0


def test_carver_thread_setting_changes_the_default_not_the_hull():
    rng = np.random.default_rng(3)
    masks = [_blobs(c, rng) for c in CAMS]
    want = Carver(CAMS, GRID).carve(masks)
    before = set_carver_threads(1)
    try:
        one = Carver(CAMS, GRID)
        assert (before, one.workers, Carver(CAMS, GRID, workers=3).workers) == (2, 1, 3)
        np.testing.assert_array_equal(one.carve(masks), want)
    finally:
        set_carver_threads(before)
    assert Carver(CAMS, GRID).workers == 2
    with pytest.raises(ValueError):
        set_carver_threads(0)
