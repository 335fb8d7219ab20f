"""The capture directory: write, read back, atomicity, bad input, derived-result folders."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from hulltrack.motion.skeleton import POSE_DIM, Motion, Skeleton
from hulltrack.recon.camera import ring_rig
from hulltrack.tools.io.capture import Capture, CaptureError, CaptureWriter, frame_name

SIZE = (64, 48)


def _skeleton() -> Skeleton:
    rng = np.random.default_rng(5)
    off = rng.normal(0, 0.1, size=(17, 3))
    off[0] = 0
    return Skeleton(off, "s5")


def _content(n_frames: int, cams, seed: int = 0):
    rng = np.random.default_rng(seed)
    w, h = SIZE
    frames = [{c.name: rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8) for c in cams}
              for _ in range(n_frames)]
    bgs = {c.name: rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8) for c in cams}
    sils = [{c.name: rng.random((h, w)) > 0.5 for c in cams} for _ in range(n_frames)]
    motion = Motion(_skeleton(), rng.normal(0, 0.3, size=(n_frames, POSE_DIM)),
                    rng.normal(0, 1, size=(n_frames, 3)), 30.0, "m",
                    [f"a{i % 2}" for i in range(n_frames)])
    return frames, bgs, sils, motion


def _write(root, cams, n_frames=4, video=None, **kw):
    frames, bgs, sils, motion = _content(n_frames, cams)
    with CaptureWriter(root, cams, 30.0, subject="s5", labels=motion.labels, video=video,
                       metadata={"volume": [[-1, -1, 0], [1, 1, 2]]}, **kw) as w:
        for name, bg in bgs.items():
            w.write_background(name, bg)
        for i, fr in enumerate(frames):
            w.write_frame(i, fr)
            w.write_true_silhouettes(i, sils[i])
        w.write_motion(motion)
    return frames, bgs, sils, motion


@pytest.fixture
def cams():
    return ring_rig(3, size=SIZE)


def test_round_trip(tmp_path, cams):
    root = tmp_path / "cap"
    frames, bgs, sils, motion = _write(root, cams)
    cap = Capture.open(root)
    assert cap.camera_names == [c.name for c in cams]
    assert cap.n_frames == 4 and len(cap) == 4 and cap.fps == 30.0 and cap.subject == "s5"
    assert cap.labels == motion.labels
    assert cap.meta["volume"] == [[-1, -1, 0], [1, 1, 2]]
    for a, b in zip(cap.cameras, cams):
        assert a.name == b.name and a.size == b.size
        np.testing.assert_allclose(a.K, b.K)
        np.testing.assert_allclose(a.R, b.R, atol=1e-12)
        np.testing.assert_allclose(a.t, b.t, atol=1e-12)
    for i, fr in cap.frames():
        for name in cap.camera_names:
            np.testing.assert_array_equal(fr[name], frames[i][name])
            np.testing.assert_array_equal(cap.true_silhouette(i, name), sils[i][name])
    for name in cap.camera_names:
        np.testing.assert_array_equal(cap.background(name), bgs[name])
    m = cap.motion()
    np.testing.assert_allclose(m.poses, motion.poses)
    np.testing.assert_allclose(m.root, motion.root)
    np.testing.assert_allclose(m.skeleton.offsets, motion.skeleton.offsets)
    assert m.labels == motion.labels
    # nothing but the capture is left beside it
    assert [p.name for p in tmp_path.iterdir()] == ["cap"]


def test_video_round_trip_and_random_access(tmp_path, cams):
    root = tmp_path / "vid"
    frames, *_ = _write(root, cams, n_frames=5, video=".avi")
    assert (root / "frames" / f"{cams[0].name}.avi").is_file()
    cap = Capture.open(root)
    order = [0, 1, 4, 2, 3, 3]  # sequential reads, a jump forward and back, a repeat
    for i in order:
        np.testing.assert_array_equal(cap.image(i, cams[1].name), frames[i][cams[1].name])
    cap.close()


def test_video_frames_out_of_order_rejected(tmp_path, cams):
    img = np.zeros((SIZE[1], SIZE[0], 3), np.uint8)
    with pytest.raises(ValueError, match="out of order"), \
            CaptureWriter(tmp_path / "v", cams, 30.0, video=".avi") as w:
        w.write_image(1, cams[0].name, img)
    assert list(tmp_path.iterdir()) == []


def test_exception_leaves_nothing(tmp_path, cams):
    with pytest.raises(RuntimeError), CaptureWriter(tmp_path / "cap", cams, 30.0) as w:
        w.write_frame(0, {c.name: np.zeros((SIZE[1], SIZE[0], 3), np.uint8) for c in cams})
        raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_incomplete_capture_rejected(tmp_path, cams):
    img = np.zeros((SIZE[1], SIZE[0], 3), np.uint8)
    with pytest.raises(CaptureError, match=cams[2].name), \
            CaptureWriter(tmp_path / "cap", cams, 30.0) as w:
        for i in range(2):
            w.write_frame(i, {c.name: img for c in cams[:2]})
        w.write_image(0, cams[2].name, img)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(CaptureError, match="labels"), \
            CaptureWriter(tmp_path / "cap", cams, 30.0, labels=["a"] * 3) as w:
        w.write_frame(0, {c.name: img for c in cams})
    assert list(tmp_path.iterdir()) == []


def test_writer_checks_images(tmp_path, cams):
    with CaptureWriter(tmp_path / "cap", cams, 30.0) as w:
        with pytest.raises(ValueError, match="uint8"):
            w.write_image(0, cams[0].name, np.zeros((SIZE[1], SIZE[0], 3), np.float32))
        with pytest.raises(ValueError, match="unknown camera"):
            w.write_image(0, "nope", np.zeros((SIZE[1], SIZE[0], 3), np.uint8))
        w.abort()
    assert list(tmp_path.iterdir()) == []


def test_an_image_that_cannot_be_written_names_the_file_and_the_free_space(tmp_path, cams,
                                                                        monkeypatch):
    """OpenCV's imwrite says only False (a full disk, here faked): the error names the file
    and the room left on its disk, and nothing is left half-written."""
    from hulltrack.tools.io import capture as capture_mod

    monkeypatch.setattr(capture_mod.cv2, "imwrite", lambda *a, **k: False)
    img = np.zeros((SIZE[1], SIZE[0], 3), np.uint8)
    full = r"000000\.png: could not be written \(\d+ MB free on its disk\)"
    with pytest.raises(OSError, match=full), CaptureWriter(tmp_path / "cap", cams, 30.0) as w:
        w.write_frame(0, {c.name: img for c in cams})
    assert list(tmp_path.iterdir()) == []


def test_existing_directory_needs_overwrite(tmp_path, cams):
    root = tmp_path / "cap"
    _write(root, cams, n_frames=2)
    with pytest.raises(FileExistsError):
        CaptureWriter(root, cams, 30.0)
    frames, *_ = _write(root, cams, n_frames=3, overwrite=True)
    cap = Capture.open(root)
    assert cap.n_frames == 3
    np.testing.assert_array_equal(cap.image(2, cams[0].name), frames[2][cams[0].name])
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cap"]


def test_missing_camera_folder(tmp_path, cams):
    root = tmp_path / "cap"
    _write(root, cams, n_frames=2)
    for p in (root / "frames" / cams[1].name).iterdir():
        p.unlink()
    (root / "frames" / cams[1].name).rmdir()
    with pytest.raises(CaptureError, match=f"camera '{cams[1].name}' has no frames"):
        Capture.open(root)


def test_missing_and_unreadable_frame(tmp_path, cams):
    root = tmp_path / "cap"
    _write(root, cams, n_frames=3)
    cap = Capture.open(root)
    path = root / "frames" / cams[2].name / frame_name(1)
    path.unlink()
    with pytest.raises(CaptureError) as err:
        cap.frame(1)
    msg = str(err.value)
    assert str(path) in msg and "frame 1" in msg and cams[2].name in msg
    path.write_bytes(b"not a png")
    with pytest.raises(CaptureError, match="unreadable"):
        cap.image(1, cams[2].name)
    cap.frame(0)  # the other frames still read
    with pytest.raises(CaptureError, match="out of range"):
        cap.frame(3)


def test_calibration_size_differs_from_frames(tmp_path, cams):
    root = tmp_path / "cap"
    _write(root, cams, n_frames=2)
    # a frame of another size, later in the sequence: found when read
    bad = root / "frames" / cams[0].name / frame_name(1)
    cv2.imwrite(str(bad), np.zeros((SIZE[1] + 2, SIZE[0], 3), np.uint8))
    cap = Capture.open(root)
    with pytest.raises(CaptureError) as err:
        cap.image(1, cams[0].name)
    msg = str(err.value)
    assert str(bad) in msg and cams[0].name in msg and "frame 1" in msg and "calibration" in msg
    # the calibration itself of another size: found when opening
    calib = json.loads((root / "calibration.json").read_text())
    calib["cameras"][cams[1].name]["width"] = SIZE[0] * 2
    (root / "calibration.json").write_text(json.dumps(calib))
    with pytest.raises(CaptureError, match=f"frame 0 of camera '{cams[1].name}'"):
        Capture.open(root)


def test_not_a_capture(tmp_path):
    with pytest.raises(CaptureError, match="capture.json"):
        Capture.open(tmp_path)


def test_derived_folders(tmp_path, cams):
    root = tmp_path / "cap"
    _write(root, cams, n_frames=1)
    cap = Capture.open(root)
    a = cap.derived("hull", {"voxel": 0.015, "backend": "fast", "volume": np.array([1.0, 2.0])})
    b = cap.derived("hull", {"backend": "fast", "volume": [1.0, 2.0], "voxel": 0.015})
    c = cap.derived("hull", {"voxel": 0.02, "backend": "fast", "volume": [1.0, 2.0]})
    assert a == b != c
    assert a.parent == root / "derived" and a.name.startswith("hull-") and a.is_dir()
    assert json.loads((a / "settings.json").read_text())["voxel"] == 0.015
    with pytest.raises(ValueError):
        cap.derived("../x", {})


def test_video_shorter_than_the_capture(tmp_path, cams):
    root = tmp_path / "vid"
    _write(root, cams, n_frames=3, video=".avi")
    meta = json.loads((root / "capture.json").read_text())
    meta["n_frames"], meta["labels"] = 5, None
    (root / "capture.json").write_text(json.dumps(meta))
    with pytest.raises(CaptureError, match=f"{cams[0].name}.avi.*3 frames"):
        Capture.open(root)
