"""Resampling: slerp of joint rotations, linear root, frame-count rule, gaps, continuity."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from hulltrack.motion.resample import continuous_rotvecs, nearest_indices, resample
from hulltrack.motion.skeleton import N_JOINTS, POSE_DIM, Motion, Skeleton


def _skeleton() -> Skeleton:
    off = np.zeros((N_JOINTS, 3))
    off[1:] = (0.0, 0.0, -0.3)
    return Skeleton(off, "s")


def _uniform_motion(n: int, fps: float, omega: np.ndarray, labels=None) -> Motion:
    """Every joint turning at a constant angular velocity about its own fixed axis."""
    t = np.arange(n) / fps
    rv = omega[None, :, :] * t[:, None, None]  # (n, 17, 3)
    root = np.stack([1.5 * t, -0.2 * t, 1.0 + 0.1 * t], axis=1)
    return Motion(_skeleton(), rv.reshape(n, POSE_DIM), root, fps, "u", labels)


@pytest.fixture
def omega():
    return np.random.default_rng(0).normal(scale=2.0, size=(N_JOINTS, 3))


def test_120_to_30_keeps_every_4th_frame(omega):
    m = _uniform_motion(343, 120.0, omega)
    r = resample(m, 30.0)
    assert len(r) == 86 and r.fps == 30.0  # frames at 0, 4, ..., 340 of 0..342
    same = Rotation.from_rotvec(r.poses.reshape(-1, 3)).inv() * \
        Rotation.from_rotvec(m.poses[::4].reshape(-1, 3))
    assert same.magnitude().max() < 1e-9
    np.testing.assert_allclose(r.root, m.root[::4], atol=1e-12)


@given(arrays(np.float64, (N_JOINTS, 3), elements=st.floats(-3.0, 3.0)),
       st.integers(2, 40), st.floats(20.0, 120.0), st.floats(10.0, 100.0))
def test_slerp_is_exact_for_constant_angular_velocity(omega, n, src_fps, fps):
    """Slerp follows a constant rotation about a fixed axis exactly, at any new rate (each
    source step turns less than pi: at most 5.2 rad/s at 20 fps)."""
    m = _uniform_motion(n, src_fps, omega)
    r = resample(m, fps)
    t = np.arange(len(r)) / fps
    duration = (n - 1) / src_fps
    assert t[-1] <= duration + 1e-6 and duration - t[-1] < 1.0 / fps + 1e-6  # frame count
    expect = Rotation.from_rotvec((omega[None] * t[:, None, None]).reshape(-1, 3))
    got = Rotation.from_rotvec(r.poses.reshape(-1, 3))
    assert (got.inv() * expect).magnitude().max() < 1e-9
    np.testing.assert_allclose(r.root[:, 0], 1.5 * np.minimum(t, duration), atol=1e-12)


def test_slerp_frame_count_example(omega):
    m = _uniform_motion(61, 60.0, 0.3 * omega)
    assert len(resample(m, 25.0)) == 26  # 0 .. 1.0 s


def test_gaps_are_interpolated_across(omega):
    m = _uniform_motion(40, 30.0, 0.2 * omega)
    keep = np.r_[0:10, 15:40]
    holed = Motion(m.skeleton, m.poses[keep], m.root[keep], 30.0, "h")
    r = resample(holed, 30.0, times=keep / 30.0)
    assert len(r) == 40
    diff = Rotation.from_rotvec(r.poses.reshape(-1, 3)).inv() * \
        Rotation.from_rotvec(m.poses.reshape(-1, 3))
    assert diff.magnitude().max() < 1e-9
    np.testing.assert_allclose(r.root, m.root, atol=1e-12)


def test_labels_come_from_the_nearest_frame(omega):
    labels = ["walk"] * 6 + ["jog"] * 6
    m = _uniform_motion(12, 120.0, omega, labels)
    r = resample(m, 50.0)  # times 0, .02, .04, .06, .08: source frames 0, 2.4, 4.8, 7.2, 9.6
    assert r.labels == ["walk", "walk", "walk", "jog", "jog"]
    np.testing.assert_array_equal(nearest_indices(np.arange(5.0), np.array([0.4, 0.6, 3.9])),
                                  [0, 1, 4])


def test_same_rate_is_a_copy(omega):
    m = _uniform_motion(5, 30.0, omega)
    r = resample(m, 30.0)
    np.testing.assert_array_equal(r.poses, m.poses)
    assert r.poses is not m.poses


def test_bad_arguments(omega):
    m = _uniform_motion(5, 30.0, omega)
    with pytest.raises(ValueError, match="'u': fps must be positive"):
        resample(m, 0.0)
    with pytest.raises(ValueError, match="'u': frame times must increase"):
        resample(m, 10.0, times=np.array([0, 1, 1, 2, 3.0]))
    with pytest.raises(ValueError, match=r"'u': \(3,\) times for 5 frames"):
        resample(m, 10.0, times=np.arange(3.0))


def test_continuous_rotvecs_through_the_wrap():
    """Three turns about z: no jumps, same rotations, the angle runs on to 6 pi."""
    t = np.linspace(0.0, 6 * np.pi, 400)
    r = Rotation.from_rotvec(np.c_[0.1 * np.sin(t), 0.1 * np.cos(3 * t), t])
    rv = continuous_rotvecs(r)
    assert np.abs(np.diff(rv, axis=0)).max() < 0.1
    assert (Rotation.from_rotvec(rv).inv() * r).magnitude().max() < 1e-9
    assert np.linalg.norm(rv[-1]) > 5.9 * np.pi
    plain = r.as_rotvec()
    assert np.abs(np.diff(plain, axis=0)).max() > 3.0  # what it avoids


QUATS = arrays(np.float64, st.tuples(st.integers(1, 8), st.integers(1, 4), st.just(4)),
               elements=st.floats(-1.0, 1.0)).filter(
    lambda q: np.linalg.norm(q, axis=-1).min() > 0.1)
"""(T, K, 4) quaternions of any rotations (not normalized)."""


@given(QUATS)
def test_continuous_rotvecs_keeps_shapes_and_rotations(q):
    r = Rotation.from_quat(q.reshape(-1, 4))
    for given_as in (r.as_rotvec().reshape(*q.shape[:-1], 3), q):
        rv = continuous_rotvecs(given_as)
        assert rv.shape == (*q.shape[:-1], 3)
        back = Rotation.from_rotvec(rv.reshape(-1, 3))
        assert (back.inv() * r).magnitude().max() < 1e-9
        assert np.all(np.linalg.norm(rv[0], axis=-1) <= np.pi + 1e-12)
