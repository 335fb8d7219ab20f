"""Camera calibration files: the capture's calibration.json, OpenCV FileStorage, Middlebury.

``calibration.json`` (DESIGN.md, "Formats")::

    {
      "format_version": 1,
      "units": "m",
      "cameras": {
        "cam0": {"width": 1024, "height": 768,
                 "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
                 "distortion": [k1, k2, p1, p2, k3],
                 "R": [[...], [...], [...]], "t": [tx, ty, tz]},
        ...
      }
    }

R and t map world to camera (``x_cam = R x_world + t``), metres, OpenCV's camera axes. Camera
order is the order of the "cameras" object.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from hulltrack.recon.camera import Camera
from hulltrack.tools.io.errors import UserError
from hulltrack.tools.io.jsonio import write_json

__all__ = [
    "FORMAT_VERSION",
    "CalibrationError",
    "import_opencv",
    "load_calibration",
    "load_middlebury",
    "save_calibration",
]

FORMAT_VERSION = 1


class CalibrationError(UserError):
    """A calibration file that cannot be read; the message names the file (and camera)."""


# ---------------------------------------------------------------------------------------------
# calibration.json
# ---------------------------------------------------------------------------------------------


def _camera_to_dict(cam: Camera) -> dict:
    return {
        "width": cam.width,
        "height": cam.height,
        "K": cam.K.tolist(),
        "distortion": cam.dist.tolist(),
        "R": cam.R.tolist(),
        "t": cam.t.tolist(),
    }


def save_calibration(cameras: Sequence[Camera], path: str | os.PathLike) -> Path:
    """Write ``calibration.json`` atomically (``jsonio.write_json``)."""
    path = Path(path)
    cameras = list(cameras)
    names = [c.name for c in cameras]
    if len(set(names)) != len(names):
        raise CalibrationError(f"{path}: duplicate camera names {names}")
    doc = {
        "format_version": FORMAT_VERSION,
        "units": "m",
        "cameras": {c.name: _camera_to_dict(c) for c in cameras},
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_json(path, doc)


def _array(entry: Mapping, key: str, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        a = np.asarray(entry[key], dtype=np.float64)
    except KeyError:
        raise CalibrationError(f"{where}: missing key {key!r}") from None
    except (TypeError, ValueError) as e:
        raise CalibrationError(f"{where}: {key} is not numeric ({e})") from None
    if a.size != int(np.prod(shape)):
        raise CalibrationError(f"{where}: {key} has {a.size} values, expected shape {shape}")
    return a.reshape(shape)


def load_calibration(path: str | os.PathLike) -> list[Camera]:
    """Read ``calibration.json`` into cameras, in file order.

    Raises
    ------
    CalibrationError : unreadable JSON, unknown format version, missing keys, wrong sizes, or
        an R that is not a rotation; the message names the file and the camera.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such calibration file") from None
    except json.JSONDecodeError as e:
        raise CalibrationError(f"{path}: not valid JSON (line {e.lineno}: {e.msg})") from None
    if not isinstance(doc, dict):
        raise CalibrationError(f"{path}: expected a JSON object")
    version = doc.get("format_version", FORMAT_VERSION)
    if version != FORMAT_VERSION:
        raise CalibrationError(
            f"{path}: format_version {version!r} (this reader knows {FORMAT_VERSION})"
        )
    cams_doc = doc.get("cameras")
    if not isinstance(cams_doc, dict) or not cams_doc:
        raise CalibrationError(f"{path}: no 'cameras' object")
    cams = []
    for name, entry in cams_doc.items():
        where = f"{path}: camera {name!r}"
        if not isinstance(entry, dict):
            raise CalibrationError(f"{where}: expected an object")
        K = _array(entry, "K", (3, 3), where)
        dist_key = "distortion" if "distortion" in entry else "dist"
        dist = _array(entry, dist_key, (5,), where) if dist_key in entry else np.zeros(5)
        R = _array(entry, "R", (3, 3), where)
        t = _array(entry, "t", (3,), where)
        for key in ("width", "height"):
            if key not in entry:
                raise CalibrationError(f"{where}: missing key {key!r}")
        try:
            w, h = int(entry["width"]), int(entry["height"])
            cams.append(Camera(str(name), K, dist, R, t, w, h))
        except (TypeError, ValueError) as e:
            raise CalibrationError(f"{path}: {e}") from None
    return cams


# ---------------------------------------------------------------------------------------------
# OpenCV FileStorage (XML / YAML)
# ---------------------------------------------------------------------------------------------

_K_KEYS = ("CameraMatrix", "camera_matrix", "cameraMatrix", "K", "intrinsic_matrix", "M")
_DIST_KEYS = (
    "DistortionCoeffs",
    "distortion_coefficients",
    "dist_coeffs",
    "distCoeffs",
    "dist_coeff",
    "D",
    "dist",
)
_R_KEYS = ("Rotation", "rotation", "R", "rvec", "rotation_vector", "rotation_matrix")
_T_KEYS = ("Translation", "translation", "T", "t", "tvec", "translation_vector")
_W_KEYS = ("image_width", "width", "ImageWidth", "imageWidth")
_H_KEYS = ("image_height", "height", "ImageHeight", "imageHeight")
_SIZE_KEYS = ("image_size", "imageSize", "ImageSize")


def _node_array(fs: cv2.FileStorage, keys: Sequence[str]) -> tuple[str, np.ndarray] | None:
    for key in keys:
        node = fs.getNode(key)
        if node.empty():
            continue
        if node.isSeq():
            vals = [node.at(i).real() for i in range(node.size())]
            return key, np.asarray(vals, dtype=np.float64)
        if node.isReal() or node.isInt():
            return key, np.asarray([node.real()], dtype=np.float64)
        m = node.mat()
        if m is not None:
            return key, np.asarray(m, dtype=np.float64)
    return None


def _node_int(fs: cv2.FileStorage, keys: Sequence[str]) -> int | None:
    found = _node_array(fs, keys)
    return None if found is None else round(float(found[1].ravel()[0]))


def _read_opencv(path: Path, name: str, units_scale: float, image_size) -> Camera:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise CalibrationError(f"{path}: cannot open as OpenCV FileStorage (XML/YAML)")
    try:
        return opencv_camera(fs, path, name, units_scale, image_size)
    finally:
        fs.release()


def opencv_camera(fs, path: Path, name: str, units_scale: float, image_size) -> Camera:
    """One camera from an open FileStorage or one of its map nodes (the keys of
    ``import_opencv``); a file holding every camera passes each camera's node."""
    where = f"{path} (camera {name!r})"
    found = _node_array(fs, _K_KEYS)
    if found is None:
        raise CalibrationError(f"{where}: no camera matrix (tried {', '.join(_K_KEYS)})")
    K = found[1]
    if K.size != 9:
        raise CalibrationError(f"{where}: {found[0]} has {K.size} values, expected 3x3")
    K = K.reshape(3, 3)
    found = _node_array(fs, _DIST_KEYS)
    dist = np.zeros(5) if found is None else found[1].ravel()
    if dist.size > 5 and np.any(dist[5:] != 0):
        raise CalibrationError(
            f"{where}: {dist.size} distortion coefficients; only k1 k2 p1 p2 k3 are supported"
        )
    dist = np.concatenate([dist, np.zeros(5)])[:5]
    found = _node_array(fs, _R_KEYS)
    if found is None:
        raise CalibrationError(f"{where}: no rotation (tried {', '.join(_R_KEYS)})")
    rot = found[1]
    if rot.size == 3:
        R, _ = cv2.Rodrigues(rot.reshape(3, 1))
    elif rot.size == 9:
        R = rot.reshape(3, 3)
    else:
        raise CalibrationError(
            f"{where}: {found[0]} has {rot.size} values (a Rodrigues vector or a 3x3 matrix)"
        )
    found = _node_array(fs, _T_KEYS)
    if found is None:
        raise CalibrationError(f"{where}: no translation (tried {', '.join(_T_KEYS)})")
    if found[1].size != 3:
        raise CalibrationError(f"{where}: {found[0]} has {found[1].size} values, expected 3")
    t = found[1].reshape(3) * units_scale
    if image_size is not None:
        w, h = (int(x) for x in image_size)
    else:
        w, h = _node_int(fs, _W_KEYS), _node_int(fs, _H_KEYS)
        if w is None or h is None:
            sz = _node_array(fs, _SIZE_KEYS)
            if sz is not None and sz[1].size == 2:
                w, h = (int(x) for x in sz[1].ravel())
        if w is None or h is None:
            raise CalibrationError(
                f"{where}: no image size in the file; pass image_size=(width, height)"
            )
    try:
        return Camera(name, K, dist, R, t, w, h)
    except ValueError as e:
        raise CalibrationError(f"{path}: {e}") from None


def import_opencv(
    paths: Sequence[str | os.PathLike] | Mapping[str, str | os.PathLike],
    units_scale: float = 1.0,
    image_size: tuple[int, int] | Mapping[str, tuple[int, int]] | None = None,
) -> list[Camera]:
    """Cameras from OpenCV FileStorage files (XML or YAML), one camera per file.

    Parameters
    ----------
    paths : a list of files, or a dict camera name -> file. For a list, the name is the file's
        stem, or its folder's name when all files share one stem (``cam1/config.xml``,
        ``cam2/config.xml`` -> ``cam1``, ``cam2``).
    units_scale : multiplies the translation to give metres (0.001 for a calibration in mm,
        such as the UU 4-camera data).
    image_size : (width, height) for all cameras, or a dict per camera name; required when the
        files hold no ``image_width`` / ``image_height`` (or ``image_size``).

    Accepted keys: camera matrix ``CameraMatrix`` / ``camera_matrix`` / ``cameraMatrix`` /
    ``K``...; distortion ``DistortionCoeffs`` / ``distortion_coefficients`` / ``dist_coeffs`` /
    ``D``... (k1 k2 p1 p2 [k3]; absent means none); rotation ``Rotation`` / ``R`` / ``rvec``...
    as a Rodrigues vector or a 3x3 matrix (world to camera); translation ``Translation`` /
    ``T`` / ``tvec``....
    """
    if isinstance(paths, Mapping):
        items = [(str(n), Path(p)) for n, p in paths.items()]
    else:
        ps = [Path(p) for p in paths]
        stems = {p.stem for p in ps}
        use_parent = len(ps) > 1 and len(stems) == 1
        items = [(p.parent.name if use_parent else p.stem, p) for p in ps]
    if not items:
        raise CalibrationError("import_opencv: no files given")
    names = [n for n, _ in items]
    if len(set(names)) != len(names):
        raise CalibrationError(f"import_opencv: camera names are not unique: {names}")
    cams = []
    for name, p in items:
        size = image_size.get(name) if isinstance(image_size, Mapping) else image_size
        if not p.is_file():
            raise CalibrationError(f"{p}: no such calibration file (camera {name!r})")
        cams.append(_read_opencv(p, name, float(units_scale), size))
    return cams


# ---------------------------------------------------------------------------------------------
# Middlebury multi-view (*_par.txt)
# ---------------------------------------------------------------------------------------------


def load_middlebury(
    par_txt: str | os.PathLike, image_size: tuple[int, int] | None = None
) -> list[Camera]:
    """Cameras of a Middlebury multi-view ``*_par.txt`` (P = K [R | t]), in file order.

    The first line holds the image count; then one line per image:
    ``name k11 k12 k13 k21 k22 k23 k31 k32 k33 r11 ... r33 t1 t2 t3``. Camera names are the
    image names without extension. ``image_size`` (width, height) defaults to the size of the
    first listed image, read from beside the file. The units are those of the file (metres for
    dinoSparseRing / templeSparseRing). No distortion.
    """
    path = Path(par_txt)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such Middlebury parameter file") from None
    rows = [(i + 1, ln.split()) for i, ln in enumerate(lines) if ln.strip()]
    if not rows:
        raise CalibrationError(f"{path}: empty file")
    first_line, head = rows[0]
    try:
        count = int(head[0])
        if len(head) != 1:
            raise ValueError
    except ValueError:
        raise CalibrationError(f"{path}, line {first_line}: expected the image count") from None
    body = rows[1:]
    if len(body) != count:
        raise CalibrationError(f"{path}: header says {count} images, found {len(body)} lines")
    if image_size is None:
        img = cv2.imread(str(path.parent / body[0][1][0]), cv2.IMREAD_UNCHANGED) if body else None
        if img is None:
            raise CalibrationError(
                f"{path}: cannot read the first image to get the size; pass image_size"
            )
        image_size = (img.shape[1], img.shape[0])
    w, h = (int(x) for x in image_size)
    cams = []
    for line_no, f in body:
        if len(f) != 22:
            raise CalibrationError(f"{path}, line {line_no}: {len(f)} fields, expected 22")
        try:
            vals = np.asarray([float(x) for x in f[1:]])
        except ValueError as e:
            raise CalibrationError(f"{path}, line {line_no}: {e}") from None
        name = Path(f[0]).stem
        try:
            cams.append(
                Camera(
                    name,
                    vals[:9].reshape(3, 3),
                    np.zeros(5),
                    vals[9:18].reshape(3, 3),
                    vals[18:],
                    w,
                    h,
                )
            )
        except ValueError as e:
            raise CalibrationError(f"{path}, line {line_no}: {e}") from None
    return cams
