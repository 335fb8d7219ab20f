"""The canonical skeleton: FK closed forms, heading removal, the Motion record, save/load."""

from __future__ import annotations

import numpy as np
import pytest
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
    load_motion,
    remove_heading,
    save_motion,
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


def test_tables_are_consistent():
    assert len(JOINTS) == len(PARENTS) == N_JOINTS == 17 and POSE_DIM == 51
    assert all(p < c for c, p in enumerate(PARENTS))  # parents first: FK in one pass
    assert len(BONES) == 16 and all(PARENTS[c] == p for p, c in BONES)


def test_rest_pose_is_the_sum_of_offsets():
    sk = _skeleton()
    rest = sk.rest_positions()
    for j, p in enumerate(PARENTS):
        if p >= 0:
            np.testing.assert_allclose(rest[j] - rest[p], sk.offsets[j])
    np.testing.assert_allclose(rest[J["lankle"], 2], -0.10 - 0.42 - 0.41)
    assert sk.height() == pytest.approx(0.93 + 0.12 + 0.23 + 0.19 + 0.10)
    np.testing.assert_allclose(sk.bone_lengths()[J["lknee"]], 0.42)


def test_knee_flexion_closed_form():
    """A knee rotation of theta about +y swings the shin backwards: ankle at L(-sin, 0, -cos)."""
    sk = _skeleton()
    theta = 0.7
    pos = forward_kinematics(sk, _pose(lknee=(0, theta, 0)))
    shin = pos[J["lankle"]] - pos[J["lknee"]]
    np.testing.assert_allclose(shin, 0.41 * np.array([-np.sin(theta), 0, -np.cos(theta)]),
                               atol=1e-12)
    rest = sk.rest_positions()
    np.testing.assert_allclose(pos[J["lknee"]], rest[J["lknee"]])  # parents unaffected
    np.testing.assert_allclose(pos[J["rankle"]], rest[J["rankle"]])


def test_rotations_compose_down_the_chain():
    sk = _skeleton()
    a, b = np.array([0.3, -0.2, 0.5]), np.array([-0.4, 0.1, 0.2])
    pose = _pose(lshoulder=a, lelbow=b)
    pos = forward_kinematics(sk, pose)
    ra, rb = Rotation.from_rotvec(a), Rotation.from_rotvec(b)
    thorax_to_elbow = ra.apply(sk.offsets[J["lelbow"]])
    np.testing.assert_allclose(pos[J["lelbow"]] - pos[J["lshoulder"]], thorax_to_elbow)
    np.testing.assert_allclose(pos[J["lwrist"]] - pos[J["lelbow"]],
                               (ra * rb).apply(sk.offsets[J["lwrist"]]), atol=1e-12)
    glob = global_rotations(pose)
    np.testing.assert_allclose(glob[J["lwrist"]], (ra * rb).as_matrix(), atol=1e-12)


def test_pelvis_rotation_and_root_move_the_whole_body():
    sk = _skeleton()
    rng = np.random.default_rng(1)
    poses = rng.normal(scale=0.3, size=(5, POSE_DIM))
    yaw = Rotation.from_euler("z", 1.1)
    rotated = poses.copy()
    rotated[:, :3] = (yaw * Rotation.from_rotvec(poses[:, :3])).as_rotvec()
    root = rng.normal(size=(5, 3))
    base = forward_kinematics(sk, poses)
    moved = forward_kinematics(sk, rotated, root)
    np.testing.assert_allclose(moved, yaw.apply(base.reshape(-1, 3)).reshape(base.shape)
                               + root[:, None], atol=1e-12)
    # bone lengths do not depend on the pose
    for p, c in BONES:
        np.testing.assert_allclose(np.linalg.norm(moved[:, c] - moved[:, p], axis=-1),
                                   np.linalg.norm(sk.offsets[c]))


def test_heading_and_its_removal():
    sk = _skeleton()
    rng = np.random.default_rng(2)
    poses = rng.normal(scale=0.2, size=(6, POSE_DIM))
    psi = np.linspace(-3.0, 3.0, 6)
    poses[:, :3] = (Rotation.from_euler("z", psi[:, None]) * Rotation.from_rotvec(
        0.1 * rng.normal(size=(6, 3)))).as_rotvec()
    free = remove_heading(poses)
    np.testing.assert_allclose(heading(free), 0.0, atol=1e-12)
    np.testing.assert_allclose(free[:, 3:], poses[:, 3:])  # only the pelvis changes
    a, b = forward_kinematics(sk, poses), forward_kinematics(sk, free)
    np.testing.assert_allclose(a[..., 2], b[..., 2], atol=1e-12)  # a yaw keeps heights
    for t in range(6):  # and is a rotation about z by the removed heading
        back = Rotation.from_euler("z", heading(poses[t])).apply(b[t])
        np.testing.assert_allclose(back, a[t], atol=1e-12)
    # removing a given yaw: a pure yaw of psi0 becomes a pure yaw of psi0 - yaw
    pure = np.zeros((1, POSE_DIM))
    pure[0, :3] = (0, 0, 0.8)
    np.testing.assert_allclose(heading(remove_heading(pure, 0.5)), 0.3)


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


@pytest.mark.parametrize("labels", [None, ["walk", "walk", "jog"]])
def test_save_load_round_trip(tmp_path, labels):
    sk = _skeleton()
    rng = np.random.default_rng(4)
    m = Motion(sk, rng.normal(size=(3, POSE_DIM)), rng.normal(size=(3, 3)), 120.0, "clip",
               labels)
    path = tmp_path / "m.npz"
    save_motion(m, path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.npz"]  # no temp file left
    back = load_motion(path)
    np.testing.assert_array_equal(back.poses, m.poses)
    np.testing.assert_array_equal(back.root, m.root)
    np.testing.assert_array_equal(back.skeleton.offsets, sk.offsets)
    assert (back.fps, back.name, back.skeleton.name, back.labels) == (120.0, "clip", "test", labels)
    with np.load(path) as z:
        np.testing.assert_allclose(z["positions"], m.positions())


def test_load_rejects_other_files(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, something=np.zeros(3))
    with pytest.raises(ValueError, match="bad.npz"):
        load_motion(bad)
