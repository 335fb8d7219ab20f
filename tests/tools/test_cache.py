"""The one cache: keyed on settings AND inputs, never stale, never switched off by a recording.

The stale cases of issue 12 (calibration.json replaced: reconstruct returned the old hulls) and
issue 13 (a --skip-bad-frames run, then the PNG restored: the empty hull stayed), and the
observers' promise: a recording or a progress bar computes the same numbers, and a cached
result can still be recorded.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from hulltrack.motion.procedural import procedural_motion
from hulltrack.recon.camera import Camera, ring_rig
from hulltrack.tools import rrlog
from hulltrack.tools.io.calibration import load_calibration, save_calibration
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.pipeline import ReconSettings, describe, feature_entry, hull_entry, reconstruct
from hulltrack.tools.studio.synth import synthesize_capture

# a coarse grid keeps each carving fast; the cache does not care about the voxel size
COARSE = ReconSettings(voxel=0.04)
N_FRAMES = 3


@pytest.fixture
def capture(tmp_path_factory):
    root = tmp_path_factory.mktemp("cache") / "walk"
    motion = procedural_motion("walk", N_FRAMES, fps=30.0, seed=0)
    synthesize_capture(motion, root, cameras=ring_rig(8, size=(160, 120)), size=(160, 120),
                       progress=False)
    return root


def _hulls_file(cap: Capture, skip: bool = False):
    return hull_entry(cap, COARSE, skip).file("hulls.npz")


def _same(a, b) -> bool:
    return len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a.body, b.body))


def test_replaced_calibration_recomputes_the_hulls(capture):
    cap = Capture.open(capture)
    before = reconstruct(cap, COARSE, progress=False)
    old_file = _hulls_file(cap)
    cams = load_calibration(capture / "calibration.json")
    # the same content written again (a new mtime) is the same calibration: a hit
    save_calibration(cams, capture / "calibration.json")
    assert _hulls_file(Capture.open(capture)) == old_file
    # every camera moved 5 cm along the world's x axis: the hull moves with them
    shift = np.array([0.05, 0.0, 0.0])
    moved = [Camera(c.name, c.K, c.dist, c.R, c.t - c.R @ shift, c.width, c.height)
             for c in cams]
    save_calibration(moved, capture / "calibration.json")
    cap = Capture.open(capture)
    assert _hulls_file(cap) != old_file
    after = reconstruct(cap, COARSE, progress=False)
    assert _hulls_file(cap).is_file()
    assert not _same(before, after)
    # the same carving, one voxel-ish further along x: centroids move by about the shift
    dx = after.body_points(1).mean(axis=0) - before.body_points(1).mean(axis=0)
    assert dx[0] == pytest.approx(0.05, abs=0.02)


def test_features_follow_their_hulls(capture):
    cap = Capture.open(capture)
    describe(cap, COARSE, progress=False)
    first = feature_entry(cap, hull_entry(cap, COARSE), "volume", None).folder
    cams = load_calibration(capture / "calibration.json")
    cams[0] = Camera(cams[0].name, cams[0].K * np.array([[1.02], [1.02], [1.0]]), cams[0].dist,
                     cams[0].R, cams[0].t, cams[0].width, cams[0].height)
    save_calibration(cams, capture / "calibration.json")
    cap = Capture.open(capture)
    assert feature_entry(cap, hull_entry(cap, COARSE), "volume", None).folder != first


def test_changed_background_or_frame_changes_the_key(capture):
    cap = Capture.open(capture)
    key = hull_entry(cap, COARSE).digest
    frame = capture / "frames" / cap.camera_names[2] / "000001.png"
    st = frame.stat()
    os.utime(frame, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # touched: cheap, not hashed
    assert hull_entry(Capture.open(capture), COARSE).digest != key
    key = hull_entry(Capture.open(capture), COARSE).digest
    bg = capture / "backgrounds" / f"{cap.camera_names[0]}.png"
    data = bg.read_bytes()
    bg.write_bytes(data)  # same content: same key
    assert hull_entry(Capture.open(capture), COARSE).digest == key


def test_skip_bad_frames_then_restored_png_is_recomputed(capture, tmp_path):
    cap = Capture.open(capture)
    full = reconstruct(cap, COARSE, progress=False)
    png = capture / "frames" / cap.camera_names[3] / "000001.png"
    aside = tmp_path / "aside.png"
    os.replace(png, aside)
    cap = Capture.open(capture)
    skipped = reconstruct(cap, COARSE, skip_bad_frames=True, progress=False)
    assert list(skipped.bad_frames) == [1] and cap.camera_names[3] in skipped.bad_frames[1]
    assert len(skipped.body[1]) == 0
    # --skip-bad-frames is in the key: a run without it does not get the empty hull
    with pytest.raises(ValueError, match="000001.png"):
        reconstruct(cap, COARSE, progress=False)
    os.replace(aside, png)
    cap = Capture.open(capture)
    again = reconstruct(cap, COARSE, skip_bad_frames=True, progress=False)
    assert again.bad_frames == {}
    assert len(again.body[1]) > 0
    assert _same(again, full)


def test_a_recording_neither_disables_the_cache_nor_changes_the_result(capture, tmp_path):
    cap = Capture.open(capture)
    plain = reconstruct(cap, COARSE, progress=False)
    out = _hulls_file(cap)
    stamp = out.stat().st_mtime_ns
    rrd = tmp_path / "cached.rrd"
    with rrlog.options(images_every=1):  # every frame's images, silhouettes and solid hull
        cached = reconstruct(cap, COARSE, rrd=rrd, progress=False)
    assert out.stat().st_mtime_ns == stamp  # not recomputed
    assert _same(cached, plain)
    # the cached result is recorded from its per-frame results (images and silhouettes read back)
    replayed = rrlog.summarize_rrd(rrd)
    assert replayed["/world/hull/solid"]["Boxes3D"] == N_FRAMES
    assert replayed["/metrics/voxels/body"]["Scalars"] == N_FRAMES
    name = cap.camera_names[0]
    assert replayed[f"/world/cameras/{name}/silhouette"]["SegmentationImage"] == N_FRAMES
    # computing while recording gives the same hulls and the same recording
    rrd2 = tmp_path / "computed.rrd"
    with rrlog.options(images_every=1):
        computed = reconstruct(cap, COARSE, rrd=rrd2, progress=False, force=True)
    assert _same(computed, plain)
    live = rrlog.summarize_rrd(rrd2)
    for entity in ("/world/hull/solid", "/world/hull/surface", "/metrics/voxels/surface",
                   f"/world/cameras/{name}/image", "/world/skeleton/truth"):
        assert live[entity] == replayed[entity]


def test_a_failed_stage_leaves_no_recording_and_no_result(capture, tmp_path):
    cap = Capture.open(capture)
    png = capture / "frames" / cap.camera_names[0] / "000002.png"
    png.write_bytes(b"not a png")
    cap = Capture.open(capture)
    rrd = tmp_path / "x.rrd"
    with pytest.raises(ValueError, match="000002.png"):
        reconstruct(cap, COARSE, rrd=rrd, progress=False)
    assert not rrd.exists() and list(tmp_path.iterdir()) == []
    assert not _hulls_file(cap).exists()
