"""Export of a track's world motion: the BVH opens in bvhio (a standard reader, the test's
oracle) with the joints where our forward kinematics puts them and the right frame time;
the CSV and JSON hold the same world positions; the Human3.6M mapping is a permutation."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.motion.bvh import read_bvh
from hulltrack.motion.procedural import BodyParams, body_skeleton
from hulltrack.motion.retarget import Y_UP_TO_WORLD, source_forward_kinematics
from hulltrack.motion.skeleton import JOINTS, POSE_DIM
from hulltrack.tools.io.motion_export import (
    H36M_FROM_JOINTS,
    H36M_JOINTS,
    export_motion,
)
from hulltrack.tools.io.track_file import WorldTrack

bvhio = pytest.importorskip("bvhio", reason="bvhio (dev dependency) is the BVH test oracle")


def _motion(seed: int, T: int = 6, fps: float = 50.0):
    rng = np.random.default_rng(seed)
    poses = rng.normal(0, 0.4, (T, POSE_DIM))
    root = np.column_stack([rng.uniform(-2, 2, (T, 2)), rng.uniform(0.8, 1.1, T)])
    world = WorldTrack(root, rng.uniform(-np.pi, np.pi, T), body_skeleton(BodyParams()),
                       "given", fps)
    return world, poses


@settings(max_examples=5, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), fps=st.sampled_from([24.0, 30.0, 50.0, 120.0]))
def test_bvh_opens_in_bvhio_with_our_world_joints(tmp_path_factory, seed, fps):
    world, poses = _motion(seed, fps=fps)
    path = export_motion("bvh", tmp_path_factory.mktemp("bvh") / "m.bvh", world, poses)
    container = bvhio.readAsBvh(str(path))
    assert container.FrameCount == len(poses)
    assert container.FrameTime == pytest.approx(1.0 / fps, rel=1e-6)
    root = bvhio.readAsHierarchy(str(path))
    names = [j.Name for j, _, _ in root.layout()]
    assert sorted(names) == sorted(JOINTS)
    expected = world.positions(poses) @ Y_UP_TO_WORLD * 100.0  # world -> BVH y up, cm
    for k in range(len(poses)):
        root.loadPose(k)
        got = {j.Name: np.array(j.PositionWorld) for j, _, _ in root.layout()}
        np.testing.assert_allclose([got[n] for n in JOINTS], expected[k], atol=1e-3)


def test_bvh_reads_back_with_the_project_reader(tmp_path):
    """motion/bvh.py (cm, y up) puts every joint back at its world position (metres, z up)."""
    world, poses = _motion(3)
    path = export_motion("bvh", tmp_path / "m.bvh", world, poses)
    src = read_bvh(path, unit=0.01, up="y")
    pos, _ = source_forward_kinematics(src)
    index = [list(src.skeleton.joints).index(j) for j in JOINTS]
    np.testing.assert_allclose(pos[:, index], world.positions(poses), atol=1e-5)
    np.testing.assert_allclose(src.times()[1] - src.times()[0], 1.0 / world.fps)


def test_csv_and_json_hold_the_world_positions(tmp_path):
    world, poses = _motion(5)
    pos = world.positions(poses)
    with open(export_motion("csv", tmp_path / "m.csv", world, poses)) as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == len(poses)
    got = np.array([[[float(r[f"{j}_{a}"]) for a in "xyz"] for j in JOINTS] for r in rows])
    np.testing.assert_allclose(got, pos, atol=2e-6)
    np.testing.assert_allclose([float(r["time_s"]) for r in rows],
                               np.arange(len(poses)) / world.fps, atol=1e-6)
    doc = json.loads(export_motion("json", tmp_path / "m.json", world, poses).read_text())
    assert doc["joint_names"] == list(JOINTS) and doc["fps"] == world.fps
    np.testing.assert_allclose(doc["positions"], pos, atol=1e-9)
    np.testing.assert_allclose(doc["root"], world.root)
    # the Human3.6M view of the same frame: joint k of H36M is ours H36M_FROM_JOINTS[k]
    h36m = np.asarray(doc["positions"])[:, doc["h36m"]["from_joints"]]
    np.testing.assert_allclose(h36m[:, H36M_JOINTS.index("LWrist")],
                               pos[:, JOINTS.index("lwrist")])


def test_h36m_mapping_is_a_permutation_that_keeps_sides():
    assert sorted(H36M_FROM_JOINTS) == list(range(len(JOINTS)))
    for h, ours in zip(H36M_JOINTS, H36M_FROM_JOINTS):
        if h[0] in "LR" and h[1].isupper():
            assert JOINTS[ours][0] == h[0].lower(), (h, JOINTS[ours])


def test_unknown_format_and_length_mismatch_are_errors(tmp_path):
    world, poses = _motion(1)
    with pytest.raises(ValueError, match="fbx"):
        export_motion("fbx", tmp_path / "m.fbx", world, poses)
    with pytest.raises(ValueError, match="poses"):
        export_motion("csv", tmp_path / "m.csv", world, poses[:-1])
