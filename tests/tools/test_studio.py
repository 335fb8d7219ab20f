"""The synthetic studio: body model, renderer, placement and synthesize_capture."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial.transform import Rotation

from hulltrack.motion.procedural import BodyParams, body_skeleton, procedural_motion
from hulltrack.motion.skeleton import JOINT_INDEX, Motion, Skeleton, forward_kinematics, heading
from hulltrack.recon.camera import Camera, ring_rig
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.studio import (
    BodyModel,
    BodyShape,
    StudioConfig,
    StudioRenderer,
    place_motion,
    synthesize_capture,
)
from hulltrack.tools.studio.synth import mean_heading


@pytest.fixture(scope="module")
def walk() -> Motion:
    return place_motion(procedural_motion("walk", 30, seed=2))


@pytest.fixture(scope="module")
def small_rig():
    return ring_rig(8, size=(256, 192))


@pytest.fixture(scope="module")
def renderer(small_rig):
    return StudioRenderer(small_rig, seed=0)


def _skewed(cams, share=0.1):
    """The rig with a skew K[0, 1] = share * fx (a shear of several pixels over the body)."""
    out = []
    for c in cams:
        K = c.K.copy()
        K[0, 1] = share * K[0, 0]
        out.append(Camera(c.name, K, c.dist, c.R, c.t, *c.size))
    return out


@pytest.fixture(scope="module", params=["plain", "skewed"])
def rig(request, small_rig, renderer):
    """(cameras, renderer): the small rig, and the same rig with a skew, whose culling
    (Camera.project) and pixel rays must agree with Camera.pixel_rays as well."""
    if request.param == "plain":
        return small_rig, renderer
    cams = _skewed(small_rig)
    return cams, StudioRenderer(cams, seed=0)


def _segment_distance(p, a, b):
    ab = b - a
    s = np.clip((p - a) @ ab / (ab @ ab), 0, 1)
    return np.linalg.norm(p - (a + s[:, None] * ab), axis=1)


# ------------------------------------------------------------------------------ body
def test_parts_follow_their_bones_rigidly(walk):
    body = BodyModel(walk.skeleton)
    rest = walk.skeleton.rest_positions()
    J = JOINT_INDEX
    f = 11
    verts, normals = body.pose(walk.poses[f], walk.root[f])
    pos = forward_kinematics(walk.skeleton, walk.poses[f], walk.root[f])
    by_name = {p.name: p for p in body.parts}
    for part, (a, b) in {"lthigh": ("lhip", "lknee"), "rshin": ("rknee", "rankle"),
                         "lupper_arm": ("lshoulder", "lelbow"),
                         "rforearm": ("relbow", "rwrist")}.items():
        sl = by_name[part].vertices
        d_rest = _segment_distance(body.rest_vertices[sl], rest[J[a]], rest[J[b]])
        d_posed = _segment_distance(verts[sl], pos[J[a]], pos[J[b]])
        np.testing.assert_allclose(d_posed, d_rest, atol=1e-9)
        assert d_rest.max() < 0.12  # a limb, not a blob
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-9)


def test_body_is_sized_from_the_skeleton(walk):
    sk = walk.skeleton
    body = BodyModel(sk)
    big = BodyModel(Skeleton(sk.offsets * 1.2, "big"))
    np.testing.assert_allclose(big.rest_vertices, 1.2 * body.rest_vertices, atol=1e-12)
    # another subject's proportions give another body, not a scaled copy
    other = BodyModel(body_skeleton(BodyParams(height=1.62, leg_ratio=0.50, shoulder_width=0.34,
                                               hip_width=0.30)))
    ext = np.ptp(body.rest_vertices, axis=0)
    ext_o = np.ptp(other.rest_vertices, axis=0)
    assert not np.allclose(ext_o / ext, (ext_o / ext)[2], rtol=0.01)
    # girth scales the limbs' radii
    fat = BodyModel(sk, BodyShape(girth=1.3))
    rest = sk.rest_positions()
    J = JOINT_INDEX
    thigh = next(p for p in body.parts if p.name == "lthigh").vertices

    def radius(b):
        return _segment_distance(b.rest_vertices[thigh], rest[J["lhip"]], rest[J["lknee"]]).max()

    assert radius(fat) == pytest.approx(1.3 * radius(body), rel=1e-9)
    with pytest.raises(ValueError):
        BodyShape(girth=0.0)


# ------------------------------------------------------------------------------ rendering
def test_silhouette_is_the_projection_of_the_body(walk, rig):
    small_rig, renderer = rig
    for f in (0, 13):
        fr = renderer.render(BodyModel(walk.skeleton), walk.poses[f], walk.root[f], f)
        pos = forward_kinematics(walk.skeleton, walk.poses[f], walk.root[f])
        for cam in small_rig:
            sil = fr.silhouettes[cam.name]
            uv, depth = cam.project(pos)
            px = np.rint(uv).astype(int)
            assert np.all(depth > 0)
            assert sil[px[:, 1], px[:, 0]].all(), cam.name  # every joint lies inside the body
            assert fr.images[cam.name].shape == (cam.height, cam.width, 3)


def test_silhouette_equals_brute_force_ray_cast(walk, rig):
    """The culled rendering (convex hulls of the parts) misses no pixel of a full ray cast."""
    small_rig, renderer = rig
    body = BodyModel(walk.skeleton)
    f = 7
    fr = renderer.render(body, walk.poses[f], walk.root[f], f)
    verts, _ = body.pose(walk.poses[f], walk.root[f])
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts.astype(np.float32)),
                        o3d.core.Tensor(body.triangles.astype(np.uint32)))
    for cam in small_rig[:3]:
        vv, uu = np.mgrid[0:cam.height, 0:cam.width]
        d = cam.pixel_rays(np.column_stack([uu.ravel(), vv.ravel()]))
        c = cam.center
        rays = np.column_stack([np.broadcast_to(c, d.shape), d]).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        with np.errstate(divide="ignore"):
            t_floor = np.where(d[:, 2] < 0, -c[2] / d[:, 2], np.inf)
        truth = (t < t_floor).reshape(cam.height, cam.width)
        assert truth.sum() > 500
        assert np.count_nonzero(truth != fr.silhouettes[cam.name]) <= 1  # float32 vs float64 rays


def test_soft_shadows_darken_the_floor_and_keep_its_chroma(walk, small_rig):
    quiet = StudioRenderer(small_rig, StudioConfig(noise_sigma=0, plate_noise_sigma=0), seed=0)
    f = 5
    fr = quiet.render(BodyModel(walk.skeleton), walk.poses[f], walk.root[f], f)
    total = 0
    for cam in small_rig:
        img = fr.images[cam.name].astype(float)
        plate = quiet.background(cam.name).astype(float)
        outside = ~fr.silhouettes[cam.name]
        np.testing.assert_array_less(img[outside].sum(axis=1), plate[outside].sum(axis=1) + 1.5)
        dark = outside & (img.sum(axis=2) < 0.85 * plate.sum(axis=2)) & (plate.sum(axis=2) > 150)
        total += dark.sum()
        chroma = img[dark] / img[dark].sum(axis=1, keepdims=True)
        chroma_b = plate[dark] / plate[dark].sum(axis=1, keepdims=True)
        assert np.abs(chroma - chroma_b).max() < 0.02
    assert total > 200  # there is a shadow, and it is soft: partly lit pixels exist too


def test_same_seed_same_frames(walk, small_rig, renderer):
    body = BodyModel(walk.skeleton)
    again = StudioRenderer(small_rig, seed=0)
    other = StudioRenderer(small_rig, seed=1)
    a = renderer.render(body, walk.poses[3], walk.root[3], 3)
    b = again.render(body, walk.poses[3], walk.root[3], 3)
    c = other.render(body, walk.poses[3], walk.root[3], 3)
    for cam in small_rig:
        np.testing.assert_array_equal(a.images[cam.name], b.images[cam.name])
        np.testing.assert_array_equal(a.silhouettes[cam.name], c.silhouettes[cam.name])
        assert not np.array_equal(a.images[cam.name], c.images[cam.name])
        np.testing.assert_array_equal(renderer.background(cam.name), again.background(cam.name))
    # the noise follows the frame index
    d = renderer.render(body, walk.poses[3], walk.root[3], 4)
    assert not np.array_equal(a.images[small_rig[0].name], d.images[small_rig[0].name])


# ------------------------------------------------------------------------------ placement
def test_treadmill_keeps_the_root_fixed_and_removes_the_mean_heading():
    raw = procedural_motion("walk", 40, seed=4)
    # turn the whole clip by 1 rad and move it away from the origin
    turn = Rotation.from_euler("z", 1.0)
    poses = raw.poses.copy()
    poses[:, :3] = (turn * Rotation.from_rotvec(poses[:, :3])).as_rotvec()
    moved = Motion(raw.skeleton, poses, turn.apply(raw.root) + [2.0, -1.0, 0.0], raw.fps,
                   raw.name, raw.labels)
    assert abs(mean_heading(moved.poses) - mean_heading(raw.poses) - 1.0) < 1e-9
    placed = place_motion(moved, "treadmill")
    np.testing.assert_allclose(placed.root[:, :2], 0.0)
    np.testing.assert_allclose(placed.root[:, 2], moved.root[:, 2])
    assert abs(mean_heading(placed.poses)) < 1e-9
    assert np.ptp(heading(placed.poses)) > 0.01  # per-frame turns remain
    # the body pose itself is unchanged: root-relative joints rotated by minus the mean heading
    rel_m = moved.positions(with_root=False)
    rel_p = placed.positions(with_root=False)
    unturn = Rotation.from_euler("z", -mean_heading(moved.poses))
    np.testing.assert_allclose(rel_p, unturn.apply(rel_m.reshape(-1, 3)).reshape(rel_m.shape),
                               atol=1e-9)
    world = place_motion(moved, "world")
    np.testing.assert_array_equal(world.poses, moved.poses)
    np.testing.assert_array_equal(world.root, moved.root)
    with pytest.raises(ValueError):
        place_motion(moved, "moon")


# ------------------------------------------------------------------------------ captures
def test_synthesize_capture_writes_a_readable_capture(tmp_path):
    motion = procedural_motion("wave_left", 16, fps=60.0, seed=1)  # resampled to 30 fps
    cams = ring_rig(4, size=(128, 96))
    studio = StudioConfig()
    out = synthesize_capture(motion, tmp_path / "cap", cameras=cams, fps=30.0, frames=(2, 5),
                             seed=7, progress=False, studio=studio)
    cap = Capture.open(out)
    assert cap.n_frames == 3 and cap.fps == 30.0 and cap.camera_names == [c.name for c in cams]
    assert cap.labels == ["wave_left"] * 3
    meta = json.loads((out / "capture.json").read_text())
    assert meta["synthetic"]["frames"] == [2, 5] and meta["synthetic"]["seed"] == 7
    truth = cap.motion()
    from hulltrack.motion.resample import resample

    expect = place_motion(resample(motion, 30.0).slice(2, 5))
    np.testing.assert_allclose(truth.poses, expect.poses, atol=1e-12)
    np.testing.assert_allclose(truth.root, expect.root, atol=1e-12)
    # frames are the renderer's, with noise seeded by the source frame index
    renderer = StudioRenderer(cams, studio, seed=7)
    body = BodyModel(truth.skeleton)
    for k in range(3):
        fr = renderer.render(body, truth.poses[k], truth.root[k], 2 + k)
        for c in cams:
            np.testing.assert_array_equal(cap.image(k, c.name), fr.images[c.name])
            np.testing.assert_array_equal(cap.true_silhouette(k, c.name), fr.silhouettes[c.name])
    for c in cams:
        np.testing.assert_array_equal(cap.background(c.name), renderer.background(c.name))
    assert [p.name for p in tmp_path.iterdir()] == ["cap"]


def test_world_placement_states_its_volume(tmp_path):
    motion = procedural_motion("walk", 4, seed=0)
    cams = ring_rig(2, size=(96, 72))
    out = synthesize_capture(motion, tmp_path / "w", cameras=cams, placement="world",
                             progress=False)
    meta = json.loads((out / "capture.json").read_text())
    lo, hi = np.array(meta["volume"])
    pos = Capture.open(out).motion().positions()
    assert np.all(pos >= lo) and np.all(pos <= hi)
    np.testing.assert_allclose(Capture.open(out).motion().root, motion.root)
    with pytest.raises(ValueError):
        synthesize_capture(motion, tmp_path / "x", cameras=cams, frames=(3, 3), progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w"]


def test_renderer_rejects_bad_rigs(small_rig):
    with pytest.raises(ValueError):
        StudioRenderer([])
    with pytest.raises(ValueError, match="unique"):
        StudioRenderer([small_rig[0], replace(small_rig[1], name=small_rig[0].name)])
