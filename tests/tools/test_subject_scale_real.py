"""The "stature" subject scale on real mocap (issue 11 §2): one subject, one scale.

The Bandai Namco takes share one skeleton. Waving the left hand lifts it above the head on
most frames, waving both keeps the hands lower: the hull's extent (the "subject" rule) then
differs between the two captures of one person, the top of the head ("stature") does not.
"""

from __future__ import annotations

import numpy as np
import pytest

from hulltrack.motion.mocap import load_mocap
from hulltrack.recon.camera import ring_rig
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.pipeline import _reconstruct
from hulltrack.tools.recon_settings import DEFAULT_RECON
from hulltrack.tools.stages import hull_scale
from hulltrack.tools.studio.synth import synthesize_capture

TAKES = {"left": "dataset-2_wave-left-hand_normal_001.bvh",
         "both": "dataset-2_wave-both-hands_normal_001.bvh"}
FRAMES = (40, 48)  # arms up in both takes (30 fps)


@pytest.fixture(scope="module")
def scales(shared_data, tmp_path_factory):
    out = {}
    for key, name in TAKES.items():
        motion = load_mocap(shared_data / "mocap/bandai_namco/dataset-2" / name, fps=30.0)
        path = synthesize_capture(motion, tmp_path_factory.mktemp(key) / "cap",
                                  cameras=ring_rig(6, size=(320, 240)), size=(320, 240),
                                  frames=FRAMES, progress=False)
        _, hulls = _reconstruct(Capture.open(path), DEFAULT_RECON, None, False, False, False)
        out[key] = {norm: hull_scale(hulls, norm) for norm in ("stature", "subject")}
    return out


def test_one_subject_one_stature(scales):
    h_left, h_both = scales["left"]["stature"][0], scales["both"]["stature"][0]
    assert h_left == pytest.approx(h_both, abs=2 * DEFAULT_RECON.voxel)
    # the Bandai skeleton's head top is about 1.45 m above its soles
    assert 1.35 < h_left < 1.55


def test_the_hull_extent_follows_the_raised_hand(scales):
    e_left, e_both = scales["left"]["subject"][0], scales["both"]["subject"][0]
    assert e_left - e_both > 0.1
    assert e_left > scales["left"]["stature"][0] + 0.1
    # radius and count are the same figures by either rule
    np.testing.assert_allclose(scales["left"]["stature"][1:], scales["left"]["subject"][1:])
