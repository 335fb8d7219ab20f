"""Mapping source skeletons onto the canonical 17 joints: solvers, template, real-file errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from hulltrack.motion.asf_amc import read_amc, read_asf
from hulltrack.motion.bvh import read_bvh
from hulltrack.motion.mocap import drop_defects, load_mocap
from hulltrack.motion.retarget import (
    NAMINGS,
    _kabsch,
    _swing,
    canonical_skeleton,
    detect_naming,
    fit_poses,
    retarget,
)
from hulltrack.motion.skeleton import (
    JOINT_INDEX,
    N_JOINTS,
    PARENTS,
    POSE_DIM,
    forward_kinematics,
    global_rotations,
)

J = JOINT_INDEX


_unit_box = st.floats(-1.0, 1.0)


@st.composite
def kabsch_problems(draw):
    """Three well-spread directions a (second singular value > 0.5), a rotation, and the
    rotated directions with noise, for T frames."""
    a = draw(arrays(np.float64, (3, 3), elements=st.floats(-2.0, 2.0)).filter(
        lambda m: np.linalg.svd(m, compute_uv=False)[1] > 0.5))
    t = draw(st.integers(1, 6))
    q = draw(arrays(np.float64, (t, 4), elements=_unit_box).filter(
        lambda q: np.linalg.norm(q, axis=1).min() > 0.1))
    noise = draw(arrays(np.float64, (t, 3, 3), elements=st.floats(-0.05, 0.05)))
    truth = Rotation.from_quat(q)
    b = np.stack([truth.apply(a[i]) for i in range(3)], axis=1) + noise  # (T, 3, 3)
    return a, b


@given(kabsch_problems())
def test_batched_kabsch_matches_scipy(problem):
    a, b = problem
    got = _kabsch(a, b)
    for t in range(len(b)):  # scipy solves one frame at a time
        ref, _ = Rotation.align_vectors(b[t], a)
        np.testing.assert_allclose(got[t], ref.as_matrix(), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(got), 1.0)


_direction = arrays(np.float64, 3, elements=st.floats(-3.0, 3.0)).filter(
    lambda v: np.linalg.norm(v) > 0.1)


@given(_direction, arrays(np.float64, st.tuples(st.integers(1, 8), st.just(3)),
                          elements=st.floats(-3.0, 3.0)).filter(
    lambda b: np.linalg.norm(b, axis=1).min() > 0.1))
def test_batched_swing_matches_scipy(a, b):
    an = a / np.linalg.norm(a)
    bn = b / np.linalg.norm(b, axis=1, keepdims=True)
    rv = _swing(a, b)
    np.testing.assert_allclose(Rotation.from_rotvec(rv).apply(an), bn, atol=1e-9)
    # the shortest arc: its angle is the angle between the directions
    np.testing.assert_allclose(np.linalg.norm(rv, axis=1), np.arccos(np.clip(bn @ an, -1, 1)),
                               atol=1e-6)
    for t in np.flatnonzero(bn @ an > -0.999):  # scipy's axis is ambiguous near opposite
        ref, _ = Rotation.align_vectors(b[t][None], a[None])
        np.testing.assert_allclose(rv[t], ref.as_rotvec(), atol=1e-7)


def test_swing_of_equal_and_opposite_directions():
    a = np.array([0.0, 0.3, -1.0])
    b = np.stack([-2 * a, 3 * a])  # opposite: any perpendicular axis, angle pi; same: identity
    rv = _swing(a, b)
    an = a / np.linalg.norm(a)
    np.testing.assert_allclose(Rotation.from_rotvec(rv).apply(an), [-an, an], atol=1e-12)
    assert np.linalg.norm(rv[1]) == 0.0 and np.linalg.norm(rv[0]) == pytest.approx(np.pi)


def _rest17() -> np.ndarray:
    """An upright subject's 17 joint positions, legs apart and arms out, facing +x."""
    p = np.zeros((N_JOINTS, 3))
    p[J["pelvis"]] = (0, 0, 1.0)
    for side, s in (("l", 1), ("r", -1)):
        p[J[side + "hip"]] = (0.03, s * 0.09, 0.9)
        p[J[side + "knee"]] = (0.05, s * 0.12, 0.48)
        p[J[side + "ankle"]] = (0.0, s * 0.13, 0.08)
        p[J[side + "shoulder"]] = (0.0, s * 0.19, 1.45)
        p[J[side + "elbow"]] = (0.0, s * 0.47, 1.40)
        p[J[side + "wrist"]] = (0.05, s * 0.72, 1.38)
    p[J["spine"]] = (-0.01, 0, 1.12)
    p[J["thorax"]] = (0.0, 0, 1.35)
    p[J["neck"]] = (0.01, 0, 1.55)
    p[J["head"]] = (0.01, 0, 1.66)
    return p


def test_canonical_skeleton_is_the_template_with_the_subjects_lengths():
    rest = _rest17()
    sk = canonical_skeleton(rest, "s")
    off = sk.offsets
    for side, s in (("l", 1), ("r", -1)):
        for joint, parent in (("knee", "hip"), ("ankle", "knee"), ("elbow", "shoulder"),
                              ("wrist", "elbow")):
            length = np.linalg.norm(rest[J[side + joint]] - rest[J[side + parent]])
            np.testing.assert_allclose(off[J[side + joint]], (0, 0, -length), atol=1e-12)
        assert s * off[J[side + "hip"]][1] > 0.08 and s * off[J[side + "shoulder"]][1] > 0.15
    for joint in ("thorax", "head"):
        assert off[J[joint]][2] > 0 and np.allclose(off[J[joint]][:2], 0)
    # the triangles keep their shape: distances from the parent are preserved
    for child, parent in (("lhip", "pelvis"), ("spine", "pelvis"), ("neck", "thorax"),
                          ("rshoulder", "thorax")):
        np.testing.assert_allclose(np.linalg.norm(off[J[child]]),
                                   np.linalg.norm(rest[J[child]] - rest[J[parent]]))


def test_rest_convention_is_the_procedural_bodys():
    """Mocap and procedural poses mean the same: the template reproduces the procedural rest."""
    from hulltrack.motion.procedural import BodyParams, body_skeleton

    body = body_skeleton(BodyParams())
    np.testing.assert_allclose(canonical_skeleton(body.rest_positions()).offsets, body.offsets,
                               atol=1e-12)


def test_raised_and_hanging_arms():
    """Hanging arms are the zero pose; arms straight up are well defined (no swing flip)."""
    sk = canonical_skeleton(_rest17())
    rest = sk.rest_positions()
    hanging, _ = fit_poses(sk, rest[None])
    np.testing.assert_allclose(hanging, 0.0, atol=1e-12)
    # raise both arms sideways through 180 degrees, with a small forward wobble
    a = np.linspace(0.0, np.pi, 91)
    poses = np.zeros((91, POSE_DIM))
    for side, s in (("l", 1.0), ("r", -1.0)):
        poses[:, 3 * J[side + "shoulder"]] = s * a
        poses[:, 3 * J[side + "shoulder"] + 1] = 0.05 * np.sin(5 * a)
    target = forward_kinematics(sk, poses)
    fit, root = fit_poses(sk, target)
    np.testing.assert_allclose(forward_kinematics(sk, fit, root), target, atol=1e-9)
    assert np.abs(np.diff(fit, axis=0)).max() < 0.1  # 2 degrees a frame: no jumps
    assert np.linalg.norm(fit[-1, 3 * J["lshoulder"]:3 * J["lshoulder"] + 3]) > 3.0


def test_canonical_skeleton_ignores_heading_and_position():
    rest = _rest17()
    turned = Rotation.from_euler("z", 2.4).apply(rest) + [3.0, -1.0, 0.0]
    np.testing.assert_allclose(canonical_skeleton(turned).offsets,
                               canonical_skeleton(rest).offsets, atol=1e-12)


def test_fit_poses_reproduces_canonical_motion():
    """Positions made by canonical FK are recovered exactly (twist aside)."""
    sk = canonical_skeleton(_rest17())
    rng = np.random.default_rng(3)
    poses = rng.normal(scale=0.5, size=(40, POSE_DIM))
    root = rng.normal(size=(40, 3))
    target = forward_kinematics(sk, poses, root)
    fit, fit_root = fit_poses(sk, target)
    np.testing.assert_allclose(fit_root, root)
    np.testing.assert_allclose(forward_kinematics(sk, fit, fit_root), target, atol=1e-9)
    # pelvis and thorax (three children each) are fully determined; leaves are identity
    np.testing.assert_allclose(global_rotations(fit)[:, J["pelvis"]],
                               global_rotations(poses)[:, J["pelvis"]], atol=1e-9)
    for leaf in ("lankle", "rwrist", "head"):
        np.testing.assert_allclose(fit[:, 3 * J[leaf]:3 * J[leaf] + 3], 0.0)


def test_unknown_naming_names_the_missing_joints():
    joints = list(NAMINGS[0].joint_map.values())
    joints.remove("LeftForeArm")
    with pytest.raises(ValueError, match=r"clip\.bvh: unknown skeleton naming; closest is "
                                         r"'cmu_motionbuilder', which lacks joints LeftForeArm"):
        detect_naming(joints, "clip.bvh")
    assert detect_naming([*joints, "LeftForeArm", "Extra"], "x").name == "cmu_motionbuilder"


# ----------------------------------------------------------------------------- real files

FAMILIES = {  # file -> naming, bounds on the retarget error in mm: mean, 95th percentile, max
    "mocap/cmu/002/02_01.bvh": ("cmu_motionbuilder", 8, 20, 30),
    "mocap/cmu/009/09_01.bvh": ("cmu_motionbuilder", 12, 30, 40),
    "mocap/cmu/131/131_01.bvh": ("cmu_3dsmax", 8, 25, 60),
    "mocap/bandai_namco/dataset-2/dataset-2_walk_normal_001.bvh": ("bandai_namco", 5, 20, 25),
    "mocap/bandai_namco/dataset-2/dataset-2_wave-left-hand_normal_001.bvh":
        ("bandai_namco", 5, 20, 25),
    "mocap/cmu/035/35_01.amc": ("cmu_acclaim", 8, 20, 30),
    "mocap/cmu/013/13_30.amc": ("cmu_acclaim", 12, 35, 70),
}


@pytest.fixture(scope="module")
def retargeted(shared_data):
    asf = read_asf(shared_data / "mocap/cmu/035/35.asf")
    out = {}
    for rel in FAMILIES:
        path = shared_data / rel
        src = read_amc(path, asf) if rel.endswith(".amc") else read_bvh(path)
        out[rel] = retarget(drop_defects(src, detect_naming(src.skeleton.joints, path), path))
    return out


@pytest.mark.parametrize("rel", list(FAMILIES))
def test_retarget_error_bounds(retargeted, rel):
    naming, mean, p95, worst = FAMILIES[rel]
    r = retargeted[rel]
    assert r.naming.name == naming
    err = r.errors() * 1000.0
    assert err[:, J["pelvis"]].max() < 1e-6  # the root is exact
    assert err.mean() < mean and np.percentile(err, 95) < p95 and err.max() < worst
    # the fitted motion is what its own FK says (no hidden state)
    np.testing.assert_allclose(r.motion.positions(), r.targets, atol=worst / 1000.0)


@pytest.mark.parametrize("rel", [r for r in FAMILIES if "walk" in r or r.endswith("_01.amc")])
def test_walkers_face_and_walk_along_pelvis_x_with_knees_bending_back(retargeted, rel):
    m = retargeted[rel].motion
    glob = global_rotations(m.poses)
    fwd, left = glob[:, 0, :, 0], glob[:, 0, :, 1]
    vel = np.gradient(m.root, axis=0) * m.fps
    assert np.median(np.sum(vel * fwd, axis=1)) > 0.8  # m/s forward, not sideways or back
    assert abs(np.median(np.sum(vel * left, axis=1))) < 0.2
    pos = m.positions()
    for hip, knee, ankle in ((1, 2, 3), (4, 5, 6)):
        normal = np.cross(pos[:, knee] - pos[:, hip], pos[:, ankle] - pos[:, knee])
        bent = np.linalg.norm(normal, axis=1) > 0.01  # more than ~3 degrees of flexion
        assert np.mean(np.sum(normal * left, axis=1)[bent] > 0) > 0.95
    np.testing.assert_array_less(0.0, np.einsum("tba,tb->ta", glob[:, 0],
                                                pos[:, J["lhip"]] - pos[:, 0])[:, 1])


@pytest.mark.parametrize("rel", list(FAMILIES))
def test_canonical_bone_lengths_constant_and_z_up(retargeted, rel):
    m = retargeted[rel].motion
    pos = m.positions()
    lengths = np.linalg.norm(pos[:, 1:] - pos[:, list(PARENTS[1:])], axis=-1)
    np.testing.assert_allclose(lengths, np.broadcast_to(m.skeleton.bone_lengths()[1:],
                                                        lengths.shape), atol=1e-9)
    ankles = pos[:, [J["lankle"], J["rankle"]], 2]
    assert np.all(pos[:, J["head"], 2] > ankles.max(axis=1) + 0.3)
    assert 0.0 < ankles.min() < 0.15


def test_bandai_files_share_one_skeleton(retargeted):
    a = retargeted["mocap/bandai_namco/dataset-2/dataset-2_walk_normal_001.bvh"].motion
    b = retargeted["mocap/bandai_namco/dataset-2/dataset-2_wave-left-hand_normal_001.bvh"].motion
    np.testing.assert_allclose(a.skeleton.offsets, b.skeleton.offsets, atol=1e-9)


def test_cmu_subject_skeleton_is_the_same_for_every_clip(shared_data, retargeted):
    other = load_mocap(shared_data / "mocap/cmu/009/09_02.bvh")
    np.testing.assert_allclose(
        other.skeleton.offsets, retargeted["mocap/cmu/009/09_01.bvh"].motion.skeleton.offsets)


@pytest.mark.parametrize("rel, lo, hi", [("mocap/cmu/035/35_01.amc", 1.2, 1.3),
                                         ("mocap/cmu/009/09_01.bvh", 3.4, 3.7)])
def test_median_root_speed(shared_data, rel, lo, hi):
    m = load_mocap(shared_data / rel)  # canonical, 30 fps
    speed = np.linalg.norm(np.diff(m.root[:, :2], axis=0), axis=1) * m.fps
    assert lo < np.median(speed) < hi
