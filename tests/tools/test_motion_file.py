"""The motion file (tools/io/motion_file.py): round trip, the arrays it holds, bad files."""

from __future__ import annotations

import numpy as np
import pytest

from hulltrack.motion.procedural import procedural_motion
from hulltrack.motion.skeleton import POSE_DIM, Motion
from hulltrack.tools.io.motion_file import load_motion, save_motion


@pytest.mark.parametrize("labels", [None, ["walk", "walk", "jog"]])
def test_save_load_round_trip(tmp_path, labels):
    sk = procedural_motion("walk", 3, seed=0).skeleton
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
    assert (back.fps, back.name, back.skeleton.name, back.labels) == (120.0, "clip", sk.name,
                                                                      labels)
    with np.load(path) as z:  # world joint positions for other tools
        np.testing.assert_allclose(z["positions"], m.positions())


def test_load_rejects_other_files(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, something=np.zeros(3))
    with pytest.raises(ValueError, match="bad.npz"):
        load_motion(bad)
    with pytest.raises(ValueError, match="missing.npz"):
        load_motion(tmp_path / "missing.npz")
