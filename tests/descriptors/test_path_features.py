"""Features along a transition path (Sec. 5.2, Eq. 3-5): end frames, translations, 0/0.

descriptors knows no skeleton: the tests pass the bone pairs (``BONES`` of the canonical
skeleton, built here with hulltrack.motion) as the pipeline does.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial import cKDTree

from hulltrack.descriptors.codebook import Codebook
from hulltrack.descriptors.path_features import (
    _Rider,
    correspondences,
    interpolate_points,
    interpolate_points_2d,
    path_shape_context_features,
    path_volume_descriptors,
    revoxelize,
    solid_surface,
)
from hulltrack.descriptors.shape_context import contour_points, shape_contexts
from hulltrack.descriptors.volume import volume_descriptor
from hulltrack.motion.skeleton import BONES, POSE_DIM, Skeleton, forward_kinematics

VOX = 0.025
OFFSETS = np.array([
    [0, 0, 0], [0, 0.1, 0], [0, 0, -0.42], [0, 0, -0.42],
    [0, -0.1, 0], [0, 0, -0.42], [0, 0, -0.42],
    [0, 0, 0.12], [0, 0, 0.25], [0, 0, 0.12], [0, 0, 0.12],
    [0, 0.17, 0], [0, 0.28, 0], [0, 0.25, 0],
    [0, -0.17, 0], [0, -0.28, 0], [0, -0.25, 0]], float)
SKEL = Skeleton(OFFSETS, "test")


def pose(rng, scale=0.5, joints=None):
    p = np.zeros(POSE_DIM)
    sel = range(1, 17) if joints is None else joints
    for j in sel:
        p[3 * j:3 * j + 3] = rng.normal(scale=scale, size=3)
    return p


def body(joints, radius=0.07):
    """Voxel centres (on the VOX lattice with corner 0) within ``radius`` of any bone."""
    lo = np.floor((joints.min(0) - radius) / VOX) - 1
    hi = np.ceil((joints.max(0) + radius) / VOX) + 1
    g = np.indices((hi - lo).astype(int)).reshape(3, -1).T
    c = (g + lo + 0.5) * VOX
    inside = np.zeros(len(c), bool)
    for p, q in BONES:
        a, b = joints[p], joints[q]
        ab = b - a
        t = np.clip(((c - a) @ ab) / max(ab @ ab, 1e-12), 0, 1)
        inside |= np.linalg.norm(c - (a + t[:, None] * ab), axis=1) <= radius
    return c[inside]


def as_set(p):
    return np.unique(np.round(p, 9), axis=0)


@pytest.fixture(scope="module")
def ends():
    rng = np.random.default_rng(1)
    root = np.array([0.3, -0.2, 0.95])
    ja = forward_kinematics(SKEL, pose(rng), root)
    jb = forward_kinematics(SKEL, pose(rng), root + [0.4, 0.1, 0.0])
    return body(ja), ja, body(jb), jb


def linear_path(ja, jb, k):
    s = np.linspace(0, 1, k)[:, None, None]
    return (1 - s) * ja + s * jb


@pytest.mark.parametrize("match,ride", [("nn", "joint"), ("joint", "joint"), ("ride", "bone"),
                                        ("nn", "bone"), ("ride", "joint")])
def test_end_frames_are_reproduced_exactly(ends, match, ride):
    pa, ja, pb, jb = ends
    out = interpolate_points(pa, ja, pb, jb, linear_path(ja, jb, 5), match=match, ride=ride,
                             bones=BONES)
    assert len(out) == 5
    np.testing.assert_array_equal(np.unique(out[0], axis=0), np.unique(pa, axis=0))
    np.testing.assert_array_equal(np.unique(out[-1], axis=0), np.unique(pb, axis=0))
    assert all(np.all(np.isfinite(o)) for o in out)


@pytest.mark.parametrize("ride", ["joint", "bone"])
def test_end_frames_exact_when_most_joints_do_not_move(ride):
    # only the left arm differs: points of every other joint hit the 0/0 case of Eq. 3
    rng = np.random.default_rng(2)
    base = pose(rng, 0.3)
    arm = base.copy()
    arm[3 * 11:3 * 14] += rng.normal(scale=0.8, size=9)
    ja = forward_kinematics(SKEL, base, [0, 0, 1.0])
    jb = forward_kinematics(SKEL, arm, [0, 0, 1.0])
    pa, pb = body(ja), body(jb)
    out = interpolate_points(pa, ja, pb, jb, linear_path(ja, jb, 4), ride=ride, bones=BONES)
    np.testing.assert_array_equal(np.unique(out[0], axis=0), np.unique(pa, axis=0))
    np.testing.assert_array_equal(np.unique(out[-1], axis=0), np.unique(pb, axis=0))


def test_zero_over_zero_takes_half_and_half():
    rng = np.random.default_rng(3)
    j = forward_kinematics(SKEL, pose(rng), [0, 0, 1.0])
    pa = j[[0, 3, 10]] + 0.01
    pb = j[[0, 3, 10]] - 0.01
    out = interpolate_points(pa, j, pb, j, np.stack([j, j]), bones=BONES)
    for o in out:
        np.testing.assert_allclose(as_set(o), as_set(j[[0, 3, 10]]), atol=1e-12)


@settings(max_examples=10, deadline=None)
@given(t=arrays(np.float64, 3, elements=st.floats(-5.0, 5.0)),
       rule=st.sampled_from([("nn", "joint"), ("ride", "bone")]))
def test_translating_the_whole_scene_translates_the_result(ends, t, rule):
    match, ride = rule
    pa, ja, pb, jb = ends
    path = linear_path(ja, jb, 4)
    path[1:3] += [[0.0, 0.05, 0.1]]
    out = interpolate_points(pa, ja, pb, jb, path, match, ride, bones=BONES)
    moved = interpolate_points(pa + t, ja + t, pb + t, jb + t, path + t, match, ride, bones=BONES)
    for o, m in zip(out, moved):
        np.testing.assert_allclose(m, o + t, atol=1e-9)


@pytest.mark.parametrize("match,ride", [("nn", "joint"), ("ride", "bone")])
def test_body_translating_along_the_path(ends, match, ride):
    # the same body at a and at b, displaced by T: frame i is the body displaced by s_i T
    pa, ja, _, _ = ends
    T = np.array([0.6, -0.35, 0.05])
    s = np.array([0.0, 0.2, 0.55, 1.0])
    path = ja + s[:, None, None] * T
    out = interpolate_points(pa, ja, pa + T, ja + T, path, match, ride, bones=BONES)
    for si, o in zip(s, out):
        d, idx = cKDTree(pa + si * T).query(o)
        assert d.max() < 1e-9
        assert len(np.unique(idx)) == len(pa)


def test_bone_ride_carries_a_swinging_forearm_rigidly():
    # the left elbow bends about z (normal to the forearm): forearm points turn with it
    rng = np.random.default_rng(7)
    def joints(angle):
        p = np.zeros(POSE_DIM)
        p[3 * 12 + 2] = angle
        return forward_kinematics(SKEL, p, [0, 0, 1.0])
    ja, jb = joints(0.0), joints(np.radians(70))
    elbow = ja[12]
    # points around the middle of the forearm (bone 12 -> 13, along +y at rest)
    t = rng.uniform(0.08, 0.17, 300)
    off = rng.normal(scale=0.015, size=(300, 3)) * [1, 0, 1]
    pa = elbow + np.column_stack([np.zeros(300), t, np.zeros(300)]) + off
    def turned(angle):
        c, s_ = np.cos(angle), np.sin(angle)
        R = np.array([[c, -s_, 0], [s_, c, 0], [0, 0, 1]])
        return elbow + (pa - elbow) @ R.T
    pb = turned(np.radians(70))
    angles = np.radians([0, 20, 45, 70])
    out = interpolate_points(pa, ja, pb, jb, np.stack([joints(a) for a in angles]),
                             match="ride", ride="bone", bones=BONES)
    for a, o in zip(angles, out):
        d, idx = cKDTree(turned(a)).query(o)
        assert d.max() < 1e-9
        assert len(np.unique(idx)) == len(pa)
    # the paper's joint ride shears the same forearm (its points only translate)
    shear = interpolate_points(pa, ja, pb, jb, np.stack([joints(a) for a in angles]),
                               match="nn", ride="joint", bones=BONES)
    assert cKDTree(turned(angles[2])).query(shear[2])[0].max() > 0.01


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**16), t=arrays(np.float64, 2, elements=st.floats(-500.0, 500.0)),
       ride=st.sampled_from(["joint", "bone"]))
def test_2d_edge_points_end_frames_and_translation(seed, t, ride):
    rng = np.random.default_rng(seed)
    ja, jb = rng.uniform(0, 400, (17, 2)), rng.uniform(0, 400, (17, 2))
    ea, eb = rng.uniform(0, 400, (200, 2)), rng.uniform(0, 400, (200, 2))
    path = linear_path(ja, jb, 6)
    out = interpolate_points_2d(ea, ja, eb, jb, path, ride=ride, bones=BONES)
    assert all(o.shape == (200, 2) for o in out)      # one-to-one: exactly 200 points
    np.testing.assert_array_equal(as_set(out[0]), as_set(ea))
    np.testing.assert_array_equal(as_set(out[-1]), as_set(eb))
    moved = interpolate_points_2d(ea + t, ja + t, eb + t, jb + t, path + t, ride=ride,
                                  bones=BONES)
    for o, m in zip(out, moved):
        np.testing.assert_allclose(m, o + t, atol=1e-9)


def test_correspondences_cover_both_sets(ends):
    pa, _, pb, _ = ends
    ia, ib = correspondences(pa, pb, "nn")
    assert set(ia) == set(range(len(pa))) and set(ib) == set(range(len(pb)))
    assert len(set(zip(ia, ib))) == len(ia)
    ia, ib = correspondences(pa, pb, "ride", joints_a=ends[1],
                             rider_b=_Rider(pb, ends[3], "bone", BONES))
    assert set(ia) == set(range(len(pa))) and set(ib) == set(range(len(pb)))


def test_revoxelize_and_solid_surface():
    rng = np.random.default_rng(5)
    cells = rng.integers(-5, 5, (50, 3))
    pts = (cells + 0.5) * VOX
    jitter = pts + rng.uniform(-0.49, 0.49, pts.shape) * VOX
    np.testing.assert_allclose(revoxelize(jitter, VOX), as_set(pts), atol=1e-12)
    # a solid ball with a one-voxel crack through its middle, and a notch (a concavity of the
    # body, two voxels wide) cut into its side
    g = np.indices((21, 21, 21)).reshape(3, -1).T - 10
    ball = g[(g ** 2).sum(1) <= 64]
    crack = ball[ball[:, 0] != 0]
    s0, b0 = solid_surface((ball + 0.5) * VOX, VOX, fill="none")
    assert len(b0) == len(ball) and len(s0) < len(ball)
    interior = ((ball ** 2).sum(1) <= 49).sum()
    assert interior <= len(ball) - len(s0)
    sc, _ = solid_surface((crack + 0.5) * VOX, VOX, fill="none")
    assert len(sc) > len(s0) + 100          # the crack opens two inner walls
    for fill in ("bridge", "close"):
        sf, bf = solid_surface((crack + 0.5) * VOX, VOX, fill=fill)
        closed = {tuple(c) for c in np.round(bf / VOX - 0.5).astype(int)}
        inner = {tuple(c) for c in ball if c[0] == 0 and (c ** 2).sum() <= 36}
        assert inner <= closed and len(bf) <= len(ball)   # the crack is sealed
        assert len(sf) - len(s0) < 0.1 * (len(sc) - len(s0))
    notch = ball[~((ball[:, 2] >= 6) & (np.abs(ball[:, 0]) <= 0) & (np.abs(ball[:, 1]) <= 3))]
    notch = notch[~((notch[:, 2] >= 6) & (np.abs(notch[:, 0] - 0.5) <= 1) & (np.abs(notch[:, 1]) <= 3))]
    _, bb = solid_surface((notch + 0.5) * VOX, VOX, fill="bridge")
    _, bc = solid_surface((notch + 0.5) * VOX, VOX, fill="close")
    assert len(bb) == len(notch)            # bridge_fill leaves a 2-wide notch alone
    assert len(bc) > len(notch)             # a closing fills it
    with pytest.raises(ValueError, match="unknown fill"):
        solid_surface(b0, VOX, fill="x")


def test_path_volume_descriptors_at_the_ends_and_under_translation(ends):
    pa, ja, pb, jb = ends
    F = path_volume_descriptors(pa, ja, pb, jb, linear_path(ja, jb, 4), VOX, fill="none",
                                bones=BONES)
    assert F.shape == (4, 1152) and np.all(np.isfinite(F))
    sa, ba = solid_surface(pa, VOX, fill="none")
    sb, bb = solid_surface(pb, VOX, fill="none")
    np.testing.assert_allclose(F[0], volume_descriptor(sa, ba), atol=1e-12)
    np.testing.assert_allclose(F[-1], volume_descriptor(sb, bb), atol=1e-12)
    # a body only translating along the path keeps its descriptor in every frame
    T = np.array([0.5, 0.3, 0.0])
    path = ja + np.array([0.0, 0.3, 0.7, 1.0])[:, None, None] * T
    G = path_volume_descriptors(pa, ja, pa + T, ja + T, path, VOX, bones=BONES)
    np.testing.assert_allclose(G, np.broadcast_to(G[0], G.shape), atol=1e-9)
    H = path_volume_descriptors(sa, ja, sb, jb, linear_path(ja, jb, 3), VOX, mode="surface",
                                body_a=ba, body_b=bb, bones=BONES)
    np.testing.assert_allclose(H[0], volume_descriptor(sa, ba), atol=1e-12)
    # the default fill leaves the end hulls (no one-voxel cracks) as they are
    E = path_volume_descriptors(pa, ja, pb, jb, linear_path(ja, jb, 3), VOX, bones=BONES)
    sa1, ba1 = solid_surface(pa, VOX)
    np.testing.assert_allclose(E[0], volume_descriptor(sa1, ba1), atol=1e-12)


def test_path_shape_context_features_at_the_ends():
    import cv2

    def mask(cx):
        m = np.zeros((300, 400), np.uint8)
        cv2.ellipse(m, (cx, 150), (40, 90), 0, 0, 360, 1, -1)
        cv2.rectangle(m, (cx - 80, 100), (cx + 80, 115), 1, -1)
        return m.astype(bool)

    ea, eb = contour_points(mask(150)), contour_points(mask(250))
    rng = np.random.default_rng(6)
    ja = rng.uniform(50, 250, (17, 2))
    jb = ja + [100.0, 0.0]
    cb = Codebook.fit(np.concatenate([shape_contexts(ea), shape_contexts(eb)]), k=10, seed=0)
    F = path_shape_context_features(ea, ja, eb, jb, linear_path(ja, jb, 5), cb, bones=BONES)
    assert F.shape == (5, 10) and np.all(F.sum(1) == 200)
    np.testing.assert_array_equal(F[0], cb.feature(shape_contexts(ea)))
    np.testing.assert_array_equal(F[-1], cb.feature(shape_contexts(eb)))


def test_bad_input():
    j = np.zeros((17, 3))
    p3 = np.ones((3, 3))
    with pytest.raises(ValueError, match="end frame a"):
        interpolate_points(np.zeros((0, 3)), j, p3, j, np.zeros((2, 17, 3)), bones=BONES)
    with pytest.raises(ValueError, match="joints_path"):
        interpolate_points(p3, j, p3, j, np.zeros((2, 16, 3)), bones=BONES)
    with pytest.raises(ValueError, match="unknown match"):
        interpolate_points(p3, j, p3, j, np.zeros((2, 17, 3)), "x", bones=BONES)
    with pytest.raises(ValueError, match="bones index joints beyond the 17"):
        interpolate_points(p3, j, p3, j, np.zeros((2, 17, 3)), bones=[(0, 1), (1, 17)])
    with pytest.raises(ValueError, match=r"bones must be a non-empty \(B, 2\)"):
        interpolate_points(p3, j, p3, j, np.zeros((2, 17, 3)), bones=[0, 1, 2])
    with pytest.raises(TypeError, match="bones"):
        interpolate_points(p3, j, p3, j, np.zeros((2, 17, 3)))  # no default skeleton


def test_bones_as_array_or_pairs_give_the_same_result(ends):
    pa, ja, pb, jb = ends
    path = linear_path(ja, jb, 3)
    a = interpolate_points(pa, ja, pb, jb, path, bones=BONES)
    b = interpolate_points(pa, ja, pb, jb, path, bones=np.array(BONES, dtype=np.int32))
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


def test_descriptors_import_no_motion():
    # descriptors sits below motion (issue 10): importing all of it loads no hulltrack.motion
    code = ("import sys, hulltrack.descriptors.path_features, hulltrack.descriptors.volume, "
            "hulltrack.descriptors.shape_context, hulltrack.descriptors.codebook, "
            "hulltrack.descriptors.normalize; "
            "print(*sorted(m for m in sys.modules if m.startswith('hulltrack.')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = out.stdout.split()
    assert "hulltrack.descriptors.path_features" in loaded
    assert all(m.split(".")[1] in ("descriptors", "recon") for m in loaded), loaded
