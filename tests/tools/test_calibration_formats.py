"""Every studio calibration format: small files written by the tests load to the same cameras."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.recon.camera import Camera, ring_rig
from hulltrack.tools.io.calibration import CalibrationError, save_calibration
from hulltrack.tools.io.calibration_formats import (
    detect_format,
    load_cameras,
    save_anipose,
    save_easymocap,
    save_opencv,
    save_panoptic,
)


def _rig(seed: int, n: int = 3) -> list[Camera]:
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        K = np.array([[rng.uniform(300, 2000), 0, rng.uniform(100, 900)],
                      [0, rng.uniform(300, 2000), rng.uniform(100, 700)], [0, 0, 1]])
        R = cv2.Rodrigues(rng.uniform(-np.pi / 2, np.pi / 2, 3))[0]
        dist = np.append(rng.uniform(-0.3, 0.3, 4) * [1, 0.5, 0.01, 0.01], rng.uniform(-0.1, 0.1))
        cams.append(Camera(f"cam{i}", K, dist, R, rng.uniform(-5, 5, 3),
                           int(rng.integers(64, 2000)), int(rng.integers(64, 2000))))
    return cams


def _write(fmt: str, cams: list[Camera], folder) -> list:
    if fmt == "hulltrack":
        return [save_calibration(cams, folder / "calibration.json")]
    if fmt == "opencv-per-camera":
        return save_opencv(cams, folder / "cv")
    if fmt == "opencv-one-file":
        return save_opencv(cams, folder / "all.xml", one_file=True)
    if fmt == "easymocap":
        return list(save_easymocap(cams, folder / "easymocap"))
    if fmt == "anipose":
        return [save_anipose(cams, folder / "calibration.toml")]
    return [save_panoptic(cams, folder / "calibration_171204_pose1.json")]


WRITERS = ("hulltrack", "opencv-per-camera", "opencv-one-file", "easymocap", "anipose",
           "panoptic")


def _same(a: list[Camera], b: list[Camera], scale: float = 1.0) -> None:
    assert [c.name for c in a] == [c.name for c in b]
    for x, y in zip(a, b):
        assert x.size == y.size
        np.testing.assert_allclose(y.K, x.K, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(y.dist, x.dist, atol=1e-12)
        np.testing.assert_allclose(y.R, x.R, atol=1e-9)
        np.testing.assert_allclose(y.t, x.t * scale, atol=1e-9)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), fmt=st.sampled_from(WRITERS))
def test_every_format_round_trips_to_the_same_cameras(tmp_path_factory, seed, fmt):
    cams = _rig(seed)
    folder = tmp_path_factory.mktemp(fmt)
    files = _write(fmt, cams, folder)
    sizes = {c.name: c.size for c in cams}  # EasyMocap stores none: the videos give it
    got, read = load_cameras(files, image_size=sizes if fmt == "easymocap" else None)
    assert read == fmt.split("-")[0]
    _same(cams, got)


@pytest.mark.parametrize("fmt", WRITERS)
def test_units_scale_multiplies_only_the_translation(tmp_path, fmt):
    cams = ring_rig(4, size=(320, 240))
    files = _write(fmt, cams, tmp_path)
    got, _ = load_cameras(files, units_scale=0.001,
                          image_size={c.name: c.size for c in cams})
    _same(cams, got, scale=0.001)
    # the camera centres scale with t: C = -R^T t
    np.testing.assert_allclose([g.center for g in got], [c.center * 0.001 for c in cams],
                               atol=1e-12)


def test_names_select_and_order_the_cameras(tmp_path):
    cams = ring_rig(5, size=(320, 240))
    files = _write("panoptic", cams, tmp_path)
    got, _ = load_cameras(files, names=[cams[3].name, cams[1].name])
    _same([cams[3], cams[1]], got)
    with pytest.raises(CalibrationError, match="cam9"):
        load_cameras(files, names=["cam9"])


def test_easymocap_without_a_size_names_the_camera(tmp_path):
    cams = ring_rig(2, size=(320, 240))
    files = save_easymocap(cams, tmp_path)
    with pytest.raises(CalibrationError, match=cams[0].name):
        load_cameras(files)


def test_detect_format_refuses_what_it_cannot_tell(tmp_path):
    p = tmp_path / "rig.txt"
    p.write_text("1 2 3\n")
    with pytest.raises(CalibrationError, match="rig.txt"):
        detect_format([p])
    with pytest.raises(CalibrationError, match="no such"):
        detect_format([tmp_path / "missing.json"])


def test_the_uu_opencv_files_read_with_their_folder_names():
    from pathlib import Path
    root = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "multiview"
    uu = root / "uu_voxel_4cam"
    if not uu.is_dir():
        pytest.skip(f"the UU 4-camera recording is not in {uu}")
    files = [uu / f"cam{i}" / "config.xml" for i in range(1, 5)]
    cams, fmt = load_cameras(files, image_size=(644, 486))
    assert fmt == "opencv" and [c.name for c in cams] == ["cam1", "cam2", "cam3", "cam4"]
    # the file is in mm: cameras 5-7 m from the board's origin
    assert all(4000 < np.linalg.norm(c.center) < 8000 for c in cams)
