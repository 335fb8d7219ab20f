"""The canonical skeleton: FK closed forms and invariances, heading removal, the Motion record.

The motion file is tested in tests/tools/test_motion_file.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from hulltrack.motion.skeleton import (
    BONES,
    JOINT_INDEX,
    JOINTS,
    N_JOINTS,
    PARENTS,
    POSE_DIM,
    Motion,
    Skeleton,
    forward_kinematics,
    global_rotations,
    heading,
    pose_matrices,
    remove_heading,
)

J = JOINT_INDEX


def _skeleton() -> Skeleton:
    """A T-pose skeleton with distinct bone lengths (metres)."""
    off = np.zeros((N_JOINTS, 3))
    off[J["lhip"]] = (0.02, 0.09, -0.10)
    off[J["rhip"]] = (0.02, -0.09, -0.10)
    off[J["lknee"]] = off[J["rknee"]] = (0, 0, -0.42)
    off[J["lankle"]] = off[J["rankle"]] = (0, 0, -0.41)
    off[J["spine"]] = (0, 0, 0.12)
    off[J["thorax"]] = (0, 0, 0.23)
    off[J["neck"]] = (0, 0, 0.19)
    off[J["head"]] = (0, 0, 0.10)
    off[J["lshoulder"]] = (-0.02, 0.18, 0.05)
    off[J["rshoulder"]] = (-0.02, -0.18, 0.05)
    off[J["lelbow"]] = (0, 0.28, 0)
    off[J["lwrist"]] = (0, 0.20, 0)
    off[J["relbow"]] = (0, -0.28, 0)
    off[J["rwrist"]] = (0, -0.20, 0)
    return Skeleton(off, "test")


def _pose(**rotvecs) -> np.ndarray:
    p = np.zeros(POSE_DIM)
    for name, rv in rotvecs.items():
        p[3 * J[name]:3 * J[name] + 3] = rv
    return p


_angle = st.floats(-3.0, 3.0, allow_nan=False)
POSES = arrays(np.float64, st.tuples(st.integers(1, 4), st.just(POSE_DIM)), elements=_angle)
"""Any (T, 51) poses (rotation vectors up to 3 rad per component)."""


@st.composite
def upright_poses(draw):
    """(T, 51) poses whose pelvis is a yaw of any angle times a tilt below ~0.9 rad, so that
    its forward axis (and with it the heading) is well defined."""
    poses = draw(POSES)
    yaw = draw(arrays(np.float64, len(poses), elements=st.floats(-np.pi, np.pi)))
    tilt = draw(arrays(np.float64, (len(poses), 3), elements=st.floats(-0.5, 0.5)))
    poses[:, :3] = (Rotation.from_euler("z", yaw[:, None]) * Rotation.from_rotvec(tilt)).as_rotvec()
    return poses


def test_tables_are_consistent():
    assert len(JOINTS) == len(PARENTS) == len(JOINT_INDEX)
    assert all(p < c for c, p in enumerate(PARENTS))  # parents first: FK in one pass
    assert len(BONES) == N_JOINTS - 1 and all(PARENTS[c] == p for p, c in BONES)  # a tree


def test_rest_pose_is_the_sum_of_offsets():
    sk = _skeleton()
    rest = sk.rest_positions()
    for j, p in enumerate(PARENTS):
        if p >= 0:
            np.testing.assert_allclose(rest[j] - rest[p], sk.offsets[j])
    np.testing.assert_allclose(rest[J["lankle"], 2], -0.10 - 0.42 - 0.41)
    assert sk.height() == pytest.approx(0.93 + 0.12 + 0.23 + 0.19 + 0.10)
    np.testing.assert_allclose(sk.bone_lengths()[J["lknee"]], 0.42)


@given(st.floats(-np.pi, np.pi))
def test_knee_flexion_closed_form(theta):
    """A knee rotation of theta about +y swings the shin backwards: ankle at L(-sin, 0, -cos)."""
    sk = _skeleton()
    pos = forward_kinematics(sk, _pose(lknee=(0, theta, 0)))
    shin = pos[J["lankle"]] - pos[J["lknee"]]
    np.testing.assert_allclose(shin, 0.41 * np.array([-np.sin(theta), 0, -np.cos(theta)]),
                               atol=1e-12)
    rest = sk.rest_positions()
    np.testing.assert_allclose(pos[J["lknee"]], rest[J["lknee"]])  # parents unaffected
    np.testing.assert_allclose(pos[J["rankle"]], rest[J["rankle"]])


_ROTVEC = arrays(np.float64, 3, elements=_angle)


@given(_ROTVEC, _ROTVEC)
def test_rotations_compose_down_the_chain(a, b):
    sk = _skeleton()
    pose = _pose(lshoulder=a, lelbow=b)
    pos = forward_kinematics(sk, pose)
    ra, rb = Rotation.from_rotvec(a), Rotation.from_rotvec(b)
    thorax_to_elbow = ra.apply(sk.offsets[J["lelbow"]])
    np.testing.assert_allclose(pos[J["lelbow"]] - pos[J["lshoulder"]], thorax_to_elbow, atol=1e-12)
    np.testing.assert_allclose(pos[J["lwrist"]] - pos[J["lelbow"]],
                               (ra * rb).apply(sk.offsets[J["lwrist"]]), atol=1e-12)
    glob = global_rotations(pose)
    np.testing.assert_allclose(glob[J["lwrist"]], (ra * rb).as_matrix(), atol=1e-12)


@given(POSES, st.floats(-np.pi, np.pi), arrays(np.float64, 3, elements=st.floats(-5, 5)))
def test_pelvis_rotation_and_root_move_the_whole_body(poses, psi, root):
    sk = _skeleton()
    yaw = Rotation.from_euler("z", psi)
    rotated = poses.copy()
    rotated[:, :3] = (yaw * Rotation.from_rotvec(poses[:, :3])).as_rotvec()
    base = forward_kinematics(sk, poses)
    moved = forward_kinematics(sk, rotated, np.broadcast_to(root, (len(poses), 3)))
    np.testing.assert_allclose(moved, yaw.apply(base.reshape(-1, 3)).reshape(base.shape)
                               + root, atol=1e-9)


@given(POSES)
def test_forward_kinematics_keeps_the_bone_lengths(poses):
    sk = _skeleton()
    pos = forward_kinematics(sk, poses)
    parents, children = np.array(BONES).T
    np.testing.assert_allclose(np.linalg.norm(pos[:, children] - pos[:, parents], axis=-1),
                               np.broadcast_to(sk.bone_lengths()[children],
                                               (len(poses), len(children))), atol=1e-12)
    np.testing.assert_allclose(pos[:, 0], np.broadcast_to(sk.offsets[0], (len(poses), 3)),
                               atol=1e-12)


@given(upright_poses())
def test_heading_removal_and_its_round_trip(poses):
    sk = _skeleton()
    free = remove_heading(poses)
    np.testing.assert_allclose(np.sin(heading(free)), 0.0, atol=1e-9)
    np.testing.assert_allclose(np.cos(heading(free)), 1.0, atol=1e-9)
    np.testing.assert_array_equal(free[:, 3:], poses[:, 3:])  # only the pelvis changes
    # removing minus the heading puts it back: the same rotations as before
    back = remove_heading(free, yaw=-heading(poses))
    np.testing.assert_allclose(pose_matrices(back), pose_matrices(poses), atol=1e-9)
    a, b = forward_kinematics(sk, poses), forward_kinematics(sk, free)
    np.testing.assert_allclose(a[..., 2], b[..., 2], atol=1e-9)  # a yaw keeps heights
    # and is a rotation about z by the removed heading
    turn = Rotation.from_euler("z", np.repeat(heading(poses), N_JOINTS)[:, None])
    np.testing.assert_allclose(turn.apply(b.reshape(-1, 3)).reshape(a.shape), a, atol=1e-9)


@given(st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi))
def test_removing_a_given_yaw_from_a_pure_yaw(psi0, yaw):
    pure = np.zeros((1, POSE_DIM))
    pure[0, :3] = (0, 0, psi0)
    got = heading(remove_heading(pure, yaw))[0]
    np.testing.assert_allclose(np.exp(1j * got), np.exp(1j * (psi0 - yaw)), atol=1e-9)


def test_skeleton_and_motion_validate_shapes():
    with pytest.raises(ValueError, match="offsets"):
        Skeleton(np.zeros((16, 3)), "bad")
    with pytest.raises(ValueError, match="offsets"):
        Skeleton(np.full((17, 3), np.nan), "bad")
    sk = _skeleton()
    with pytest.raises(ValueError, match="poses must be"):
        Motion(sk, np.zeros((4, 50)), np.zeros((4, 3)), 30.0, "m")
    with pytest.raises(ValueError, match="labels"):
        Motion(sk, np.zeros((4, 51)), np.zeros((4, 3)), 30.0, "m", ["walk"] * 3)


def test_motion_positions_and_slice():
    sk = _skeleton()
    rng = np.random.default_rng(3)
    m = Motion(sk, rng.normal(scale=0.2, size=(8, POSE_DIM)), rng.normal(size=(8, 3)), 30.0,
               "m", [f"a{i}" for i in range(8)])
    np.testing.assert_allclose(m.positions(with_root=False)[:, 0], 0.0)
    np.testing.assert_allclose(m.positions()[:, 0], m.root)
    s = m.slice(2, 5)
    assert len(s) == 3 and s.labels == ["a2", "a3", "a4"]
    np.testing.assert_allclose(s.positions(), m.positions()[2:5])


@given(POSES, st.booleans(), st.floats(1.0, 240.0))
def test_motion_to_dict_from_dict_round_trip(poses, with_labels, fps):
    sk = _skeleton()
    labels = [f"a{i % 2}" for i in range(len(poses))] if with_labels else None
    m = Motion(sk, poses, np.cumsum(poses[:, :3], axis=0), fps, "clip", labels)
    back = Motion.from_dict(m.to_dict())
    np.testing.assert_array_equal(back.poses, m.poses)
    np.testing.assert_array_equal(back.root, m.root)
    np.testing.assert_array_equal(back.skeleton.offsets, sk.offsets)
    assert (back.fps, back.name, back.skeleton.name, back.labels) == (fps, "clip", "test", labels)
