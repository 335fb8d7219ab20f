"""tools/io/calibration.py: calibration.json round trip and errors, OpenCV FileStorage import."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from hulltrack.recon.camera import Camera, ring_rig
from hulltrack.tools.io import atomic
from hulltrack.tools.io.calibration import (
    FORMAT_VERSION,
    CalibrationError,
    import_opencv,
    load_calibration,
    save_calibration,
)


def _rig_with_distortion() -> list[Camera]:
    cams = ring_rig(4, size=(640, 480))
    dists = [(-0.1 * i, 0.01 * i, 1e-4 * i, -2e-4 * i, 0.001 * i) for i in range(4)]
    return [Camera(c.name, c.K, d, c.R, c.t, c.width, c.height) for c, d in zip(cams, dists)]


def _same(a: Camera, b: Camera, atol: float = 0.0) -> None:
    assert a.name == b.name and a.size == b.size
    for f in ("K", "dist", "R", "t"):
        np.testing.assert_allclose(getattr(a, f), getattr(b, f), rtol=0, atol=atol, err_msg=f)


def test_round_trip(tmp_path):
    cams = _rig_with_distortion()
    path = save_calibration(cams, tmp_path / "capture" / "calibration.json")
    back = load_calibration(path)
    assert [c.name for c in back] == [c.name for c in cams]
    for a, b in zip(cams, back):
        _same(a, b)  # JSON floats round-trip exactly
    doc = json.loads(path.read_text())
    assert doc["format_version"] == FORMAT_VERSION
    assert set(doc["cameras"]["cam0"]) == {"width", "height", "K", "distortion", "R", "t"}
    assert list(tmp_path.joinpath("capture").iterdir()) == [path]  # no temp file left


def test_failed_write_leaves_old_file_intact(tmp_path, monkeypatch):
    cams = _rig_with_distortion()
    path = save_calibration(cams, tmp_path / "calibration.json")
    before = path.read_text()

    def broken_fsync(fd):  # the temp file is written in part, then the disk is full
        raise OSError("disk full")

    monkeypatch.setattr(atomic.os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="disk full"):
        save_calibration(cams[:2], path)
    assert path.read_text() == before
    assert list(tmp_path.iterdir()) == [path]


def _write(tmp_path, doc) -> str:
    p = tmp_path / "calibration.json"
    p.write_text(json.dumps(doc) if not isinstance(doc, str) else doc)
    return p


def _doc() -> dict:
    return {
        "format_version": 1,
        "cameras": {
            c.name: {
                "width": c.width,
                "height": c.height,
                "K": c.K.tolist(),
                "distortion": c.dist.tolist(),
                "R": c.R.tolist(),
                "t": c.t.tolist(),
            }
            for c in ring_rig(2)
        },
    }


def test_errors_name_file_and_camera(tmp_path):
    doc = _doc()
    del doc["cameras"]["cam1"]["K"]
    with pytest.raises(
        CalibrationError, match=r"calibration\.json: camera 'cam1': missing key 'K'"
    ):
        load_calibration(_write(tmp_path, doc))

    doc = _doc()
    doc["cameras"]["cam0"]["R"][0][1] += 0.05
    with pytest.raises(CalibrationError, match=r"calibration\.json.*'cam0'.*not a rotation"):
        load_calibration(_write(tmp_path, doc))

    doc = _doc()
    doc["cameras"]["cam0"]["t"] = [1.0, 2.0]
    with pytest.raises(CalibrationError, match=r"'cam0': t has 2 values"):
        load_calibration(_write(tmp_path, doc))

    doc = _doc()
    doc["format_version"] = 99
    with pytest.raises(CalibrationError, match="format_version 99"):
        load_calibration(_write(tmp_path, doc))

    with pytest.raises(CalibrationError, match="not valid JSON"):
        load_calibration(_write(tmp_path, '{"cameras": '))
    with pytest.raises(CalibrationError, match="no such calibration file"):
        load_calibration(tmp_path / "missing.json")
    assert issubclass(CalibrationError, ValueError)


@pytest.mark.parametrize("units, scale", [("m", 1.0), ("cm", 0.01), ("mm", 0.001)])
def test_units_are_honoured(tmp_path, units, scale):
    """"units" scales the translations to metres; the rest of the camera is unitless."""
    doc = _doc()
    doc["units"] = units
    for cam in doc["cameras"].values():
        cam["t"] = [v / scale for v in cam["t"]]
    got = load_calibration(_write(tmp_path, doc))
    (tmp_path / "m").mkdir()
    for a, b in zip(got, load_calibration(_write(tmp_path / "m", _doc()))):
        np.testing.assert_allclose(a.t, b.t, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(a.K, b.K)


@pytest.mark.parametrize("edit, message", [
    (lambda d: d.update(units="furlong"), "units 'furlong' unknown"),
    (lambda d: d["cameras"]["cam0"].update(width=float("inf")), "'cam0'.*image width"),
    (lambda d: d["cameras"]["cam0"].update(height=None), "'cam0'.*image height"),
    (lambda d: d["cameras"]["cam0"]["K"][2].__setitem__(2, 0.0), "'cam0'.*K"),
    (lambda d: d["cameras"]["cam0"].update(distortion=[float("nan")] * 5),
     "'cam0'.*distortion must be finite"),
])
def test_bad_values_are_refused_by_file_and_camera(tmp_path, edit, message):
    doc = _doc()
    edit(doc)
    with pytest.raises(CalibrationError, match=r"calibration\.json: .*" + message):
        load_calibration(_write(tmp_path, doc))


def test_not_utf8_names_the_file(tmp_path):
    path = tmp_path / "calibration.json"
    path.write_bytes(b"\xff\xfe{")
    with pytest.raises(CalibrationError, match=r"calibration\.json: not a UTF-8"):
        load_calibration(path)


def _write_fs(path, entries: dict) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for k, v in entries.items():
        fs.write(k, v)
    fs.release()


@pytest.mark.parametrize("ext", ["xml", "yml"])
def test_import_opencv_key_styles_and_units(tmp_path, ext):
    cams = _rig_with_distortion()[:3]
    paths = []
    for i, c in enumerate(cams):
        d = tmp_path / c.name
        d.mkdir()
        rvec, _ = cv2.Rodrigues(c.R)
        if i == 0:  # the UU style: Rodrigues vector, translation in mm, size given by caller
            entries = {
                "CameraMatrix": c.K,
                "DistortionCoeffs": c.dist.reshape(1, 5),
                "Rotation": rvec,
                "Translation": c.t.reshape(3, 1) * 1000,
            }
        elif i == 1:  # the OpenCV calibration sample style, with a 3x3 rotation
            entries = {
                "camera_matrix": c.K,
                "distortion_coefficients": c.dist.reshape(5, 1),
                "R": c.R,
                "T": c.t.reshape(3, 1) * 1000,
            }
        else:  # four distortion coefficients
            entries = {
                "K": c.K,
                "dist_coeffs": c.dist[:4].reshape(1, 4),
                "rvec": rvec.ravel(),
                "tvec": c.t * 1000,
            }
        _write_fs(d / f"config.{ext}", entries)
        paths.append(d / f"config.{ext}")
    back = import_opencv(paths, units_scale=0.001, image_size=(640, 480))
    assert [c.name for c in back] == ["cam0", "cam1", "cam2"]  # folder names (shared stem)
    for i, (a, b) in enumerate(zip(cams, back)):
        if i == 2:
            a = Camera(a.name, a.K, np.r_[a.dist[:4], 0.0], a.R, a.t, a.width, a.height)
        _same(a, b, atol=1e-9)


def test_import_opencv_size_from_file_and_errors(tmp_path):
    c = ring_rig(1, size=(800, 600))[0]
    p = tmp_path / "left.yml"
    _write_fs(p, {"K": c.K, "R": c.R, "T": c.t, "image_width": 800, "image_height": 600})
    (cam,) = import_opencv({"left": p})
    assert cam.name == "left"
    _same(Camera("left", c.K, c.dist, c.R, c.t, 800, 600), cam, atol=1e-12)

    q = tmp_path / "nosize.yml"
    _write_fs(q, {"K": c.K, "R": c.R, "T": c.t})
    with pytest.raises(CalibrationError, match=r"nosize\.yml.*image size"):
        import_opencv([q])
    r = tmp_path / "norot.yml"
    _write_fs(r, {"K": c.K, "T": c.t, "image_width": 800, "image_height": 600})
    with pytest.raises(CalibrationError, match=r"norot\.yml \(camera 'norot'\): no rotation"):
        import_opencv([r])
    s = tmp_path / "badrot.yml"
    _write_fs(s, {"K": c.K, "R": 1.1 * c.R, "T": c.t, "image_width": 8, "image_height": 6})
    with pytest.raises(CalibrationError, match=r"badrot\.yml.*'badrot'.*not a rotation"):
        import_opencv([s])
    with pytest.raises(CalibrationError, match="no such calibration file"):
        import_opencv([tmp_path / "absent.xml"])


def test_import_uu_config_xml(shared_data):
    root = shared_data / "multiview" / "uu_voxel_4cam"
    paths = sorted(root.glob("cam*/config.xml"))
    assert len(paths) == 4
    cams = import_opencv(paths, units_scale=0.001, image_size=(644, 486))
    assert [c.name for c in cams] == ["cam1", "cam2", "cam3", "cam4"]
    for c in cams:
        assert 480 < c.K[0, 0] < 500 and 480 < c.K[1, 1] < 500  # config.xml, not intrinsics.xml
        assert c.dist[0] < -0.3  # strong barrel distortion
        assert 3.5 < np.linalg.norm(c.center) < 6.5  # metres from the board origin
        # the board origin is in front of every camera and inside its image
        uv, depth = c.project(np.zeros((1, 3)))
        assert depth[0] > 0
        assert 0 <= uv[0, 0] < c.width and 0 <= uv[0, 1] < c.height
