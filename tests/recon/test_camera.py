"""recon/camera.py: projection, centre, pixel rays, rotation checks, the ring rig."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hulltrack.recon.camera import Camera, intrinsics, look_at, ring_rig

K = np.array([[500.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]])


def _random_camera(seed: int, dist=(0.0,) * 5) -> Camera:
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=seed).as_matrix()
    t = rng.normal(size=3)
    return Camera("c", K, np.asarray(dist), R, t, 640, 480)


def test_project_known_points_identity_pose():
    cam = Camera("c", K, None, np.eye(3), np.zeros(3), 640, 480)
    pts = np.array([[0.0, 0.0, 1.0], [0.2, -0.1, 2.0], [-1.0, 0.5, 4.0]])
    uv, depth = cam.project(pts)
    expected = np.array([[320.0, 240.0], [320 + 500 * 0.1, 240 - 400 * 0.05], [195.0, 290.0]])
    np.testing.assert_allclose(uv, expected, atol=1e-9)
    np.testing.assert_allclose(depth, [1.0, 2.0, 4.0])
    _, d = cam.project(np.array([[0.0, 0.0, -1.0]]))
    assert d[0] < 0  # behind the camera


def test_project_with_pose_matches_projection_matrix():
    cam = _random_camera(3)
    X = cam.center + np.random.default_rng(1).normal(size=(50, 3)) + 5 * cam.R[2]
    uv, depth = cam.project(X)
    h = np.column_stack([X, np.ones(len(X))]) @ cam.projection_matrix().T
    np.testing.assert_allclose(uv, h[:, :2] / h[:, 2:], rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(depth, h[:, 2], rtol=1e-12)


def test_project_applies_distortion():
    dist = np.array([-0.2, 0.05, 0.001, -0.002, 0.01])
    cam = Camera("c", K, dist, np.eye(3), np.zeros(3), 640, 480)
    x, y = 0.3, -0.2
    r2 = x * x + y * y
    radial = 1 + dist[0] * r2 + dist[1] * r2**2 + dist[4] * r2**3
    xd = x * radial + 2 * dist[2] * x * y + dist[3] * (r2 + 2 * x * x)
    yd = y * radial + dist[2] * (r2 + 2 * y * y) + 2 * dist[3] * x * y
    uv, _ = cam.project(np.array([[x, y, 1.0]]))
    np.testing.assert_allclose(uv[0], [500 * xd + 320, 400 * yd + 240], atol=1e-9)


def test_center_is_minus_rt_t():
    for seed in range(5):
        cam = _random_camera(seed)
        np.testing.assert_allclose(cam.center, -cam.R.T @ cam.t, atol=1e-12)
        np.testing.assert_allclose(cam.to_camera(cam.center[None]), 0.0, atol=1e-12)


@pytest.mark.parametrize("dist", [(0.0,) * 5, (-0.12, 0.03, 0.0008, -0.0005, 0.002)])
def test_pixel_rays_round_trip(dist):
    cam = _random_camera(7, dist)
    rng = np.random.default_rng(2)
    # points in front of the camera, inside the image
    cam_pts = np.column_stack([rng.uniform(-0.5, 0.5, 200), rng.uniform(-0.4, 0.4, 200)])
    cam_pts = np.column_stack([cam_pts, np.ones(200)]) * rng.uniform(1, 10, (200, 1))
    X = (cam_pts - cam.t) @ cam.R  # R^T (x - t)
    uv, _ = cam.project(X)
    rays = cam.pixel_rays(uv)
    want = (X - cam.center) / np.linalg.norm(X - cam.center, axis=1, keepdims=True)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(rays, want, atol=2e-6)


def test_rotation_validation():
    R = np.eye(3)
    R[0, 1] = 0.01  # not orthonormal
    with pytest.raises(ValueError, match="camera 'bad'.*not a rotation"):
        Camera("bad", K, None, R, np.zeros(3), 640, 480)
    with pytest.raises(ValueError, match="camera 'mirror'.*not a rotation"):
        Camera("mirror", K, None, np.diag([1.0, 1.0, -1.0]), np.zeros(3), 640, 480)
    with pytest.raises(ValueError, match="finite"):
        Camera("nan", K, None, np.eye(3), np.array([0, np.nan, 0]), 640, 480)
    with pytest.raises(ValueError, match="image size"):
        Camera("size", K, None, np.eye(3), np.zeros(3), 0, 480)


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
