"""``hulltrack import`` (issue 12 §1): units and up detection, the volume, the sanity report and
the frame count, on a synthetic recording written in another studio's conventions (mm, y up,
EasyMocap files, image folders) and on the UU 4-camera recording when ../shared has it."""

from __future__ import annotations

import logging
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.motion.procedural import procedural_sequence
from hulltrack.recon.camera import Camera, ring_rig
from hulltrack.tools.cli import main
from hulltrack.tools.io.calibration_formats import save_easymocap
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.pipeline import reconstruct
from hulltrack.tools.studio.synth import synthesize_capture
from hulltrack.tools.studio_import import import_recording
from hulltrack.tools.studio_import.frame import (
    UNITS,
    UPS,
    detect_units,
    detect_up,
    to_world,
)
from hulltrack.tools.studio_import.sources import FrameSource, background_plate
from hulltrack.tools.studio_import.volume import parse_volume, triangulate_rays

UU = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "multiview" / \
    "uu_voxel_4cam"


def _from_world(cams: list[Camera], unit: str, up: str) -> list[Camera]:
    """The rig as a studio calibrated in ``unit`` with ``up`` as its up axis would write it:
    the inverse of ``to_world``."""
    A = UPS[up]
    s = UNITS[unit]
    return [Camera(c.name, c.K, c.dist, c.R @ A, c.t / s, c.width, c.height) for c in cams]


@settings(max_examples=12, deadline=None)
@given(unit=st.sampled_from(list(UNITS)), up=st.sampled_from(list(UPS)),
       radius=st.floats(2.0, 8.0), height=st.floats(1.0, 3.5), n=st.integers(3, 8))
def test_units_and_up_are_detected_and_undone(unit, up, radius, height, n):
    rig = ring_rig(n, radius=radius, height=height, size=(320, 240))
    written = _from_world(rig, unit, up)
    assert detect_units(written)[0] == unit
    assert detect_up(written) == up
    back = to_world(written, UNITS[unit], up)
    for a, b in zip(rig, back):
        np.testing.assert_allclose(b.R, a.R, atol=1e-12)
        np.testing.assert_allclose(b.center, a.center, atol=1e-9)


def test_triangulated_rays_meet_at_their_common_point():
    rng = np.random.default_rng(0)
    p = rng.normal(size=3)
    origins = rng.normal(size=(5, 3)) * 4
    d = p - origins
    assert np.allclose(triangulate_rays(origins, d / np.linalg.norm(d, axis=1)[:, None]), p)


def test_parse_volume_rejects_a_bad_box():
    assert parse_volume("-1,-1,0,1,1,2") == ((-1, -1, 0), (1, 1, 2))
    with pytest.raises(ValueError, match="--volume"):
        parse_volume("1,1,0,-1,-1,2")


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A synthetic studio written as a foreign recording: an image folder per camera, a
    background image folder, EasyMocap calibration files in mm with y up."""
    root = tmp_path_factory.mktemp("recording")
    rig = ring_rig(6, size=(200, 150))
    motion = procedural_sequence([("walk", 12)], fps=25.0)
    cap = Capture.open(synthesize_capture(motion, root / "synthetic", cameras=rig,
                                          size=(200, 150), fps=25.0, progress=False))
    for c in rig:
        (root / "video" / c.name).mkdir(parents=True)
        (root / "bg" / c.name).mkdir(parents=True)
        for i in range(cap.n_frames):
            cv2.imwrite(str(root / "video" / c.name / f"img{i:03d}.png"),
                        cv2.cvtColor(cap.image(i, c.name), cv2.COLOR_RGB2BGR))
        for k in range(3):
            cv2.imwrite(str(root / "bg" / c.name / f"{k}.png"),
                        cv2.cvtColor(cap.background(c.name), cv2.COLOR_RGB2BGR))
    files = save_easymocap(_from_world(rig, "mm", "+y"), root / "calib")
    return root, rig, cap, files


def test_import_undoes_a_foreign_studio(recording, tmp_path, caplog):
    root, rig, cap, files = recording
    names = [c.name for c in rig]
    with caplog.at_level(logging.INFO):
        report = import_recording(files, {n: root / "video" / n for n in names},
                                  tmp_path / "cap", {n: root / "bg" / n for n in names},
                                  fps=25.0)
    assert (report.format, report.units, report.up) == ("easymocap", "mm", "+y")
    assert report.ok, report.checks
    assert "sanity:" in caplog.text
    out = Capture.open(tmp_path / "cap")
    assert out.n_frames == cap.n_frames and out.meta["import"]["checks"] == report.checks
    for a, b in zip(rig, out.cameras):
        np.testing.assert_allclose(b.R, a.R, atol=1e-9)
        np.testing.assert_allclose(b.t, a.t, atol=1e-9)
    np.testing.assert_array_equal(out.image(3, names[0]), cap.image(3, names[0]))
    # the volume holds the subject: the found box contains every true joint
    lo, hi = (np.array(v) for v in out.meta["volume"])
    joints = cap.motion().positions().reshape(-1, 3)
    assert (joints > lo).all() and (joints < hi).all()


def test_import_warns_on_implausible_units_and_reports_an_empty_hull(recording, tmp_path,
                                                                     caplog):
    root, rig, _, files = recording
    names = [c.name for c in rig]
    with caplog.at_level(logging.WARNING):
        report = import_recording(files, {n: root / "video" / n for n in names},
                                  tmp_path / "cap", {n: root / "bg" / n for n in names},
                                  units="m", up="+y", fps=25.0, frames=slice(0, 3))
    assert "implausible" in caplog.text
    failed = {c["check"] for c in report.checks if not c["ok"]}
    # read as metres the cameras stand kilometres away and the subject is a speck: no hull
    assert "hull not empty" in failed


def test_a_wrong_up_puts_the_cameras_below_the_floor(recording, tmp_path):
    root, rig, _, files = recording
    names = [c.name for c in rig]
    report = import_recording(files, {n: root / "video" / n for n in names}, tmp_path / "c",
                              units="mm", up="-y", fps=25.0, frames=slice(0, 2))
    assert not next(c for c in report.checks if c["check"] == "cameras above the floor")["ok"]


def test_background_plate_is_the_per_pixel_median(tmp_path):
    rng = np.random.default_rng(1)
    frames = rng.integers(0, 256, (5, 8, 10, 3), dtype=np.uint8)
    for k, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"{k}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    np.testing.assert_array_equal(background_plate(tmp_path, "cam"), np.median(frames, 0))


def test_frame_count_is_what_decodes(tmp_path, caplog):
    """An AVI whose headers claim 9 frames and which holds 7 (as the UU videos claim 428 and
    hold 426): the count is 7, with a warning naming the file."""
    path = tmp_path / "v.avi"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25, (32, 24))
    for k in range(7):
        vw.write(np.full((24, 32, 3), 30 * k, np.uint8))
    vw.release()
    data = bytearray(path.read_bytes())
    for chunk, at in ((b"avih", 16), (b"strh", 32)):  # dwTotalFrames, the stream's dwLength
        i = data.find(chunk) + 8 + at
        data[i:i + 4] = struct.pack("<I", 9)
    path.write_bytes(bytes(data))
    src = FrameSource(path, "cam")
    assert src.claimed() == 9
    with caplog.at_level(logging.WARNING):
        assert src.count() == 7
    assert "v.avi" in caplog.text and "9 frames, 7 decode" in caplog.text
    assert [i for i, _ in src.frames(2)] == [2, 3, 4, 5, 6]


@pytest.mark.skipif(not UU.is_dir(), reason=f"the UU 4-camera recording is not in {UU}")
def test_import_and_reconstruct_the_uu_recording(tmp_path, capsys):
    argv = ["import", "--calibration", *[str(UU / f"cam{i}" / "config.xml") for i in range(1, 5)],
            "--board", str(UU / "checkerboard.xml"), "--frames", "0:3", "--out",
            str(tmp_path / "uu")]
    for i in range(1, 5):
        argv += ["--video", f"cam{i}={UU / f'cam{i}' / 'video.avi'}",
                 "--background", f"cam{i}={UU / f'cam{i}' / 'background.avi'}",
                 "--checkerboard", f"cam{i}={UU / f'cam{i}' / 'checkerboard.avi'}"]
    assert main(argv) == 0
    cap = Capture.open(tmp_path / "uu")
    rep = cap.meta["import"]
    assert (rep["units"], rep["up"], cap.n_frames, cap.fps) == ("mm", "-z", 3, 50.0)
    # the containers claim 428 frames; 426 decode on every camera
    assert rep["decodable"] == {f"cam{i}": 426 for i in range(1, 5)}
    checks = {c["check"]: c for c in rep["checks"]}
    assert checks["cameras above the floor"]["ok"] and checks["hull not empty"]["ok"]
    # the supplied calibration is ~1.3x too large against its own 115 mm board
    board = checks["checkerboard scale"]
    assert not board["ok"] and all(1.25 < r < 1.4 for r in board["ratios"].values())
    hulls = reconstruct(cap, progress=False)
    assert all(len(b) > 1000 for b in hulls.body)


def test_overlay_paints_where_the_hull_projects():
    from hulltrack.tools.studio_import.overlay import hull_figure, overlay_hull
    rig = ring_rig(3, size=(120, 90))
    pts = np.random.default_rng(0).uniform([-0.2, -0.2, 0.5], [0.2, 0.2, 1.5], (300, 3))
    black = np.zeros((90, 120, 3), np.uint8)
    out = overlay_hull(black, rig[0], pts)
    uv, _ = rig[0].project(pts)
    px = uv.round().astype(int)
    assert (out[px[:, 1], px[:, 0]].sum(axis=1) > 0).all()
    far = np.ones((90, 120), bool)
    far[max(px[:, 1].min() - 3, 0):px[:, 1].max() + 4, max(px[:, 0].min() - 3, 0):
        px[:, 0].max() + 4] = False
    assert not out[far].any()  # nothing painted away from the hull
    fig = hull_figure({c.name: black for c in rig}, rig, pts, pts, tile=50)
    assert fig.shape == (50, 150, 3)


def test_sanity_reports_a_volume_that_cuts_the_hull_or_that_cameras_miss(recording, tmp_path):
    root, rig, _, files = recording
    names = [c.name for c in rig]
    common = {"backgrounds": {n: root / "bg" / n for n in names}, "fps": 25.0,
              "frames": slice(0, 2)}
    videos = {n: root / "video" / n for n in names}
    small = import_recording(files, videos, tmp_path / "a", volume=((-0.3, -0.3, 0.0),
                                                                    (0.3, 0.3, 1.0)), **common)
    failed = {c["check"] for c in small.checks if not c["ok"]}
    assert failed == {"hull inside the volume"}
    huge = import_recording(files, videos, tmp_path / "b", volume=((-6.0, -6.0, 0.0),
                                                                   (6.0, 6.0, 4.0)), **common)
    assert "volume seen by every camera" in {c["check"] for c in huge.checks if not c["ok"]}


def _floor_board_image(cam: Camera, cols: int, rows: int, square: float) -> np.ndarray:
    """The view of a checkerboard of (cols + 1) x (rows + 1) squares lying on the floor
    around the origin, rendered by casting every pixel's ray onto z = 0."""
    v, u = np.mgrid[0:cam.height, 0:cam.width]
    rays = cam.pixel_rays(np.column_stack([u.ravel(), v.ravel()]).astype(float))
    s = -cam.center[2] / rays[:, 2]
    xy = cam.center[:2] + s[:, None] * rays[:, :2]
    ij = np.floor(xy / square + np.array([cols + 1, rows + 1]) / 2).astype(int)
    inside = (s > 0) & (ij[:, 0] >= 0) & (ij[:, 0] <= cols) & (ij[:, 1] >= 0) & \
        (ij[:, 1] <= rows)
    img = np.full(len(s), 128, np.uint8)
    margin = (s > 0) & (np.abs(xy) < (np.array([cols + 3, rows + 3]) * square / 2)).all(1)
    img[margin] = 255
    img[inside & ((ij[:, 0] + ij[:, 1]) % 2 == 0)] = 0
    return np.repeat(img.reshape(cam.height, cam.width, 1), 3, axis=2)


def test_board_check_measures_the_calibration_scale():
    from hulltrack.tools.studio_import.board import board_check, parse_board
    rig = ring_rig(2, radius=2.0, height=2.0, size=(480, 360), target=(0.0, 0.0, 0.0))
    board = parse_board("8x6x115")
    images = {c.name: _floor_board_image(c, 8, 6, 0.115) for c in rig}
    right = board_check(rig, images, board, "mm", 1e-3)
    assert right["ok"] and all(r == pytest.approx(1.0, abs=0.01)
                               for r in right["ratios"].values())
    # the same images with a calibration whose lengths are 1.3x too large
    scaled = to_world(rig, 1.3, "+z")
    wrong = board_check(scaled, images, board, "mm", 1e-3)
    assert not wrong["ok"] and "--scale 0.77" in wrong["message"]
    assert all(r == pytest.approx(1.3, abs=0.013) for r in wrong["ratios"].values())
