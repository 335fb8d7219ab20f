"""recon/camera.py: the one projection (distortion and skew), centre, pixel rays, rotation
checks, the ring rig."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from hulltrack.recon.camera import Camera, intrinsics, look_at, ring_rig

K = np.array([[500.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])
DIST = np.array([-0.12, 0.03, 0.0008, -0.0005, 0.002])

# hypothesis: a camera pose (rotation from a non-degenerate quaternion), a skew and a share of
# DIST (signed), the amounts real calibrations have
quaternions = arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(
    lambda q: np.linalg.norm(q) > 0.1)
translations = arrays(np.float64, 3, elements=st.floats(-3, 3))
skews = st.floats(-40.0, 40.0)
dist_shares = st.floats(-1.0, 1.0)


def _camera(q, t, skew=0.0, dist=(0.0,) * 5) -> Camera:
    Ks = K.copy()
    Ks[0, 1] = skew
    return Camera("c", Ks, np.asarray(dist), Rotation.from_quat(q).as_matrix(), t, 640, 480)


def _points_in_view(cam: Camera, seed: int, n: int = 200) -> np.ndarray:
    """World points in front of the camera whose normalized coordinates lie in the image."""
    rng = np.random.default_rng(seed)
    xy = np.column_stack([rng.uniform(-0.5, 0.5, n), rng.uniform(-0.4, 0.4, n)])
    cam_pts = np.column_stack([xy, np.ones(n)]) * rng.uniform(1, 10, (n, 1))
    return (cam_pts - cam.t) @ cam.R  # R^T (x - t)


def test_project_known_points_identity_pose():
    cam = Camera("c", K, None, np.eye(3), np.zeros(3), 640, 480)
    pts = np.array([[0.0, 0.0, 1.0], [0.2, -0.1, 2.0], [-1.0, 0.5, 4.0]])
    uv, depth = cam.project(pts)
    expected = np.array([[320.0, 240.0], [320 + 500 * 0.1, 240 - 400 * 0.05], [195.0, 290.0]])
    np.testing.assert_allclose(uv, expected, atol=1e-9)
    np.testing.assert_allclose(depth, [1.0, 2.0, 4.0])
    _, d = cam.project(np.array([[0.0, 0.0, -1.0]]))
    assert d[0] < 0  # behind the camera


@settings(max_examples=40, deadline=None)
@given(q=quaternions, t=translations, skew=skews, seed=st.integers(0, 2**16))
def test_project_matches_projection_matrix_skew_included(q, t, skew, seed):
    cam = _camera(q, t, skew)
    X = _points_in_view(cam, seed, 50)
    uv, depth = cam.project(X)
    h = np.column_stack([X, np.ones(len(X))]) @ cam.projection_matrix().T
    np.testing.assert_allclose(uv, h[:, :2] / h[:, 2:], rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(depth, h[:, 2], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("skew", [0.0, 7.5])
def test_project_applies_distortion_then_k(skew):
    dist = np.array([-0.2, 0.05, 0.001, -0.002, 0.01])
    Ks = K.copy()
    Ks[0, 1] = skew
    cam = Camera("c", Ks, dist, np.eye(3), np.zeros(3), 640, 480)
    x, y = 0.3, -0.2
    r2 = x * x + y * y
    radial = 1 + dist[0] * r2 + dist[1] * r2**2 + dist[4] * r2**3
    xd = x * radial + 2 * dist[2] * x * y + dist[3] * (r2 + 2 * x * x)
    yd = y * radial + dist[2] * (r2 + 2 * y * y) + 2 * dist[3] * x * y
    uv, _ = cam.project(np.array([[x, y, 1.0]]))
    np.testing.assert_allclose(uv[0], [500 * xd + skew * yd + 320, 400 * yd + 240], atol=1e-9)


@pytest.mark.parametrize("dist", [(0.0,) * 5, (-0.15, 0.04, 0.002, -0.001, 0.003)])
def test_project_matches_opencv_and_is_batch_invariant(dist):
    # cv2.projectPoints is the reference of the skew-free model (it ignores K[0, 1])
    rng = np.random.default_rng(0)
    for cam in (_camera(Rotation.random(random_state=s).as_quat(), rng.normal(size=3), 0.0, dist)
                for s in range(3)):
        X = _points_in_view(cam, 1, 500)
        uv, depth = cam.project(X)
        rvec, _ = cv2.Rodrigues(cam.R)
        uv_cv, _ = cv2.projectPoints(np.ascontiguousarray(X), rvec, cam.t, cam.K, cam.dist)
        np.testing.assert_allclose(uv, uv_cv.reshape(-1, 2), rtol=0, atol=1e-7)
        np.testing.assert_allclose(depth, cam.to_camera(X)[:, 2], rtol=1e-12)
        # batch invariance, bit for bit (the hull's chunked tables rely on it)
        perm = rng.permutation(len(X))
        np.testing.assert_array_equal(cam.project(X[perm])[0], uv[perm])
        np.testing.assert_array_equal(cam.project(X[:7])[0], uv[:7])


@settings(max_examples=40, deadline=None)
@given(x=st.floats(-0.6, 0.6), ys=arrays(np.float64, 8, elements=st.floats(-0.5, 0.5)),
       skew=skews)
def test_skew_shears_u_by_y_and_zero_skew_adds_exactly_nothing(x, ys, skew):
    # identity pose, no distortion: u = fx x + s y + cx. Without skew u is the same float for
    # every y (the skew term adds exactly 0, so skew-free cameras keep their old pixels)
    pts = np.column_stack([np.full(len(ys), x), ys, np.ones(len(ys))])
    u0 = Camera("c", K, None, np.eye(3), np.zeros(3), 640, 480).project(pts)[0][:, 0]
    assert np.all(u0 == u0[0])
    Ks = K.copy()
    Ks[0, 1] = skew
    uv = Camera("s", Ks, None, np.eye(3), np.zeros(3), 640, 480).project(pts)[0]
    np.testing.assert_allclose(uv[:, 0] - u0, skew * ys, atol=1e-9)
    np.testing.assert_allclose(uv[:, 1], 400 * ys + 240, atol=1e-9)


@settings(max_examples=30, deadline=None)
@given(q=quaternions, t=translations)
def test_center_is_minus_rt_t(q, t):
    cam = _camera(q, t)
    np.testing.assert_allclose(cam.center, -cam.R.T @ cam.t, atol=1e-12)
    np.testing.assert_allclose(cam.to_camera(cam.center[None]), 0.0, atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(q=quaternions, t=translations, skew=skews, share=dist_shares, seed=st.integers(0, 2**16))
def test_pixel_rays_invert_project(q, t, skew, share, seed):
    cam = _camera(q, t, skew, share * DIST)
    X = _points_in_view(cam, seed)
    uv, _ = cam.project(X)
    rays = cam.pixel_rays(uv)
    want = (X - cam.center) / np.linalg.norm(X - cam.center, axis=1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(rays, want, atol=2e-6)
    # and back: a point on each ray projects to the pixel it came from
    back, depth = cam.project(cam.center + 3.0 * rays)
    assert np.all(depth > 0)
    np.testing.assert_allclose(back, uv, atol=2e-3)


def test_rotation_validation():
    R = np.eye(3)
    R[0, 1] = 0.01  # not orthonormal
    with pytest.raises(ValueError, match="camera 'bad'.*not a rotation"):
        Camera("bad", K, None, R, np.zeros(3), 640, 480)
    with pytest.raises(ValueError, match="camera 'mirror'.*not a rotation"):
        Camera("mirror", K, None, np.diag([1.0, 1.0, -1.0]), np.zeros(3), 640, 480)
    with pytest.raises(ValueError, match="finite"):
        Camera("nan", K, None, np.eye(3), np.array([0, np.nan, 0]), 640, 480)
    with pytest.raises(ValueError, match="image width"):
        Camera("size", K, None, np.eye(3), np.zeros(3), 0, 480)


def _with(K0, i, j, v):
    K1 = np.array(K0, dtype=float)
    K1[i, j] = v
    return K1


@pytest.mark.parametrize("Kbad, message", [
    (np.zeros((3, 3)), "upper-triangular|focal"),
    (_with(K, 0, 0, 0.0), "focal lengths"),
    (_with(K, 1, 1, -500.0), "focal lengths"),
    (_with(K, 2, 0, 0.5), "upper-triangular"),
    (_with(K, 2, 2, 2.0), r"K\[2,2\] must be 1"),
])
def test_intrinsics_validation(Kbad, message):
    """A K that is not a pinhole's is refused by name (issue 13: it used to drop the camera
    from the carving without a word)."""
    with pytest.raises(ValueError, match=f"camera 'k'.*({message})"):
        Camera("k", Kbad, None, np.eye(3), np.zeros(3), 640, 480)


@pytest.mark.parametrize("dist, size", [((np.nan, 0, 0, 0, 0), (640, 480)),
                                        ((0, np.inf, 0, 0, 0), (640, 480)),
                                        (None, (float("inf"), 480)), (None, (640.5, 480)),
                                        (None, (640, -1)), (None, ("wide", 480)),
                                        (None, (True, 480))])
def test_distortion_and_size_validation(dist, size):
    with pytest.raises(ValueError, match="camera 'd'"):
        Camera("d", K, None if dist is None else np.asarray(dist, float), np.eye(3),
               np.zeros(3), *size)


def test_look_at_and_intrinsics():
    c, target = np.array([3.0, -1.0, 2.0]), np.array([0.0, 0.5, 1.0])
    R = look_at(c, target)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[2], (target - c) / np.linalg.norm(target - c))
    assert R[1, 2] < 0  # image y (down) points to world -z
    Kr = intrinsics(1024, 768, 50.0)
    # the left and right image borders subtend the horizontal field of view
    half = np.degrees(np.arctan((Kr[0, 2] + 0.5) / Kr[0, 0]))
    assert 2 * half == pytest.approx(50.0, abs=1e-9)


def test_ring_rig_geometry():
    cams = ring_rig(8, radius=4.0, height=2.0, size=(1024, 768), target=(0.0, 0.0, 0.9))
    assert len(cams) == 8 and len({c.name for c in cams}) == 8
    target = np.array([0.0, 0.0, 0.9])
    for c in cams:
        assert c.size == (1024, 768)
        assert np.hypot(*c.center[:2]) == pytest.approx(4.0)
        assert c.center[2] == pytest.approx(2.0)
        uv, depth = c.project(target[None])
        np.testing.assert_allclose(uv[0], c.K[:2, 2], atol=1e-9)  # looks at the target
        assert depth[0] == pytest.approx(np.linalg.norm(c.center - target))
    az = np.degrees(np.arctan2([c.center[1] for c in cams], [c.center[0] for c in cams]))
    np.testing.assert_allclose(np.diff(np.unwrap(np.radians(az))), np.radians(45.0), atol=1e-12)
