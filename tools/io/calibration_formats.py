"""The calibration formats studios have, read into (and written from) ``Camera`` lists.

Every reader returns the cameras with the translation in the file's own length units times
``units_scale`` (the importer detects the units, tools/studio_import/frame.py) and R, t
mapping world to camera in OpenCV's axes, as ``recon.camera.Camera``:

- ``hulltrack``: the capture's own ``calibration.json`` (tools/io/calibration.py; metres);
- ``opencv``: OpenCV FileStorage (XML / YAML), one file per camera (``import_opencv``) or one
  file for all whose top-level maps are the cameras (``load_opencv_all``);
- ``easymocap``: EasyMocap's ``intri.yml`` (``names``, ``K_<cam>``, ``dist_<cam>``) and
  ``extri.yml`` (``R_<cam>`` Rodrigues or ``Rot_<cam>`` 3x3, ``T_<cam>``); metres; no image
  size (it comes from the videos);
- ``anipose``: aniposelib's ``calibration.toml``, one ``[cam_<i>]`` table per camera with
  ``name``, ``size`` [w, h], ``matrix``, ``distortions``, ``rotation`` (Rodrigues) and
  ``translation``; the board's units (usually mm);
- ``panoptic``: CMU Panoptic ``calibration_<seq>.json``: ``cameras`` [{``name``,
  ``resolution`` [w, h], ``K``, ``distCoef``, ``R``, ``t`` [[x], [y], [z]]}]; centimetres.

``load_cameras(paths)`` detects the format from the file names and contents; the writers
(``save_*``) exist for tests and for handing a rig to those tools.
"""

from __future__ import annotations

import json
import os
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path

import cv2
import numpy as np

from hulltrack.recon.camera import Camera
from hulltrack.tools.io.atomic import atomic_path, write_text
from hulltrack.tools.io.calibration import (
    CalibrationError,
    import_opencv,
    load_calibration,
    opencv_camera,
)
from hulltrack.tools.io.jsonio import read_json, write_json

__all__ = ["FORMATS", "FORMAT_UNITS", "detect_format", "load_anipose", "load_cameras",
           "load_easymocap", "load_opencv_all", "load_panoptic", "save_anipose",
           "save_easymocap", "save_opencv", "save_panoptic"]

FORMATS = ("hulltrack", "opencv", "easymocap", "anipose", "panoptic")
# the units each format is written in by its own tool (None: whatever the user chose)
FORMAT_UNITS = {"hulltrack": "m", "opencv": None, "easymocap": "m", "anipose": None,
                "panoptic": "cm"}

Size = tuple[int, int] | Mapping[str, tuple[int, int]] | None


def _size_of(image_size: Size, name: str) -> tuple[int, int] | None:
    return image_size.get(name) if isinstance(image_size, Mapping) else image_size


def _camera(path: Path, name: str, K, dist, R, t, size, units_scale: float) -> Camera:
    """A Camera from raw values; R may be a Rodrigues vector; errors name file and camera."""
    where = f"{path} (camera {name!r})"
    if size is None:
        raise CalibrationError(f"{where}: no image size in the file; give the camera's video")
    try:
        R = np.asarray(R, dtype=np.float64)
        if R.size == 3:
            R = cv2.Rodrigues(R.reshape(3, 1))[0]
        dist = np.asarray(dist, dtype=np.float64).ravel()
        if dist.size > 5 and np.any(dist[5:] != 0):
            raise CalibrationError(f"{where}: {dist.size} distortion coefficients; only "
                                   "k1 k2 p1 p2 k3 are supported")
        t = np.asarray(t, dtype=np.float64).reshape(3) * units_scale
        return Camera(name, np.asarray(K, dtype=np.float64).reshape(3, 3), dist[:5], R, t,
                      int(size[0]), int(size[1]))
    except CalibrationError:
        raise
    except (TypeError, ValueError) as exc:
        raise CalibrationError(f"{where}: {exc}") from None


# --------------------------------------------------------------------------- OpenCV
def load_opencv_all(path: str | os.PathLike, units_scale: float = 1.0,
                    image_size: Size = None) -> list[Camera]:
    """Every camera of one OpenCV FileStorage file whose top-level maps are the cameras
    (``cam1: {camera_matrix: ..., rvec: ..., tvec: ...}``); keys as ``import_opencv``."""
    path = Path(path)
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise CalibrationError(f"{path}: cannot open as OpenCV FileStorage (XML/YAML)")
    try:
        # a cv2.FileNode is no dict: iterating it does not give its keys
        names = [k for k in fs.root().keys() if fs.getNode(k).isMap()]  # noqa: SIM118
        if not names:
            raise CalibrationError(f"{path}: no camera maps at the top level")
        return [opencv_camera(fs.getNode(n), path, n, float(units_scale), _size_of(image_size, n))
                for n in names]
    finally:
        fs.release()


def _write_opencv_camera(fs: cv2.FileStorage, cam: Camera) -> None:
    fs.write("image_width", cam.width)
    fs.write("image_height", cam.height)
    fs.write("camera_matrix", cam.K)
    fs.write("distortion_coefficients", cam.dist.reshape(1, 5))
    fs.write("rotation_matrix", cam.R)
    fs.write("translation_vector", cam.t.reshape(3, 1))


def save_opencv(cameras: Sequence[Camera], out: str | os.PathLike,
                one_file: bool = False) -> list[Path]:
    """OpenCV FileStorage: ``out/<cam>.yml`` per camera, or with ``one_file`` the one file
    ``out`` (.yml / .xml) holding a map per camera. Returns the files written."""
    out = Path(out)
    targets = [(out, list(cameras))] if one_file else [(out / f"{c.name}.yml", [c])
                                                       for c in cameras]
    for path, cams in targets:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path) as tmp:
            # FileStorage picks its syntax from the name: keep the suffix on the temp file
            tmp_named = Path(f"{tmp}{path.suffix}")
            fs = cv2.FileStorage(str(tmp_named), cv2.FILE_STORAGE_WRITE)
            for c in cams:
                if one_file:
                    fs.startWriteStruct(c.name, cv2.FileNode_MAP)
                _write_opencv_camera(fs, c)
                if one_file:
                    fs.endWriteStruct()
            fs.release()
            os.replace(tmp_named, tmp)
    return [p for p, _ in targets]


# --------------------------------------------------------------------------- EasyMocap
def _read_storage(path: Path) -> cv2.FileStorage:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    if not fs.isOpened():
        raise CalibrationError(f"{path}: cannot open as OpenCV FileStorage (YAML)")
    return fs


def _mat(fs: cv2.FileStorage, key: str, path: Path) -> np.ndarray | None:
    node = fs.getNode(key)
    if node.empty():
        return None
    m = node.mat()
    if m is None:
        raise CalibrationError(f"{path}: {key} is not a matrix")
    return np.asarray(m, dtype=np.float64)


def load_easymocap(intri: str | os.PathLike, extri: str | os.PathLike,
                   units_scale: float = 1.0, image_size: Size = None) -> list[Camera]:
    """EasyMocap's ``intri.yml`` + ``extri.yml``, in the order of intri's ``names``."""
    intri, extri = Path(intri), Path(extri)
    fi, fe = _read_storage(intri), _read_storage(extri)
    try:
        node = fi.getNode("names")
        if node.empty() or not node.isSeq():
            raise CalibrationError(f"{intri}: no 'names' list of cameras")
        names = [node.at(i).string() for i in range(node.size())]
        cams = []
        for n in names:
            K = _mat(fi, f"K_{n}", intri)
            if K is None:
                raise CalibrationError(f"{intri}: no K_{n} (camera {n!r})")
            dist = _mat(fi, f"dist_{n}", intri)
            R = _mat(fe, f"Rot_{n}", extri)
            R = _mat(fe, f"R_{n}", extri) if R is None else R
            t = _mat(fe, f"T_{n}", extri)
            if R is None or t is None:
                raise CalibrationError(f"{extri}: no R_{n} / T_{n} (camera {n!r})")
            cams.append(_camera(intri, n, K, np.zeros(5) if dist is None else dist, R, t,
                                _size_of(image_size, n), units_scale))
        return cams
    finally:
        fi.release()
        fe.release()


def save_easymocap(cameras: Sequence[Camera], folder: str | os.PathLike) -> tuple[Path, Path]:
    """``folder/intri.yml`` and ``folder/extri.yml`` as EasyMocap writes them."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = folder / "intri.yml", folder / "extri.yml"
    for path, write in zip(paths, ("intri", "extri")):
        with atomic_path(path) as tmp:
            tmp_named = Path(f"{tmp}.yml")
            fs = cv2.FileStorage(str(tmp_named), cv2.FILE_STORAGE_WRITE)
            fs.write("names", [c.name for c in cameras])
            for c in cameras:
                if write == "intri":
                    fs.write(f"K_{c.name}", c.K)
                    fs.write(f"dist_{c.name}", c.dist.reshape(1, 5))
                else:
                    fs.write(f"R_{c.name}", cv2.Rodrigues(c.R)[0])
                    fs.write(f"Rot_{c.name}", c.R)
                    fs.write(f"T_{c.name}", c.t.reshape(3, 1))
            fs.release()
            os.replace(tmp_named, tmp)
    return paths


# --------------------------------------------------------------------------- aniposelib
def load_anipose(path: str | os.PathLike, units_scale: float = 1.0,
                 image_size: Size = None) -> list[Camera]:
    """aniposelib's ``calibration.toml``: the ``[cam_*]`` tables, in file order."""
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such calibration file") from None
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"{path}: not valid TOML ({exc})") from None
    tables = [(k, v) for k, v in doc.items() if isinstance(v, dict) and k != "metadata"]
    if not tables:
        raise CalibrationError(f"{path}: no [cam_*] tables")
    cams = []
    for key, c in tables:
        name = str(c.get("name", key))
        missing = [k for k in ("matrix", "rotation", "translation") if k not in c]
        if missing:
            raise CalibrationError(f"{path}: [{key}] (camera {name!r}) lacks {missing}")
        size = _size_of(image_size, name) or c.get("size")
        cams.append(_camera(path, name, c["matrix"], c.get("distortions", np.zeros(5)),
                            c["rotation"], c["translation"], size, units_scale))
    return cams


def _toml_list(a) -> str:
    a = np.asarray(a)
    if a.ndim == 1:
        return "[ " + ", ".join(repr(float(x)) if a.dtype.kind == "f" else str(int(x))
                                for x in a) + ",]"
    return "[ " + ", ".join(_toml_list(r) for r in a) + ",]"


def save_anipose(cameras: Sequence[Camera], path: str | os.PathLike) -> Path:
    """A ``calibration.toml`` as aniposelib's ``CameraGroup.dump`` writes it."""
    lines = []
    for i, c in enumerate(cameras):
        lines += [f"[cam_{i}]", f"name = {json.dumps(c.name)}",
                  f"size = {_toml_list(np.array(c.size))}", f"matrix = {_toml_list(c.K)}",
                  f"distortions = {_toml_list(c.dist)}",
                  f"rotation = {_toml_list(cv2.Rodrigues(c.R)[0].ravel())}",
                  f"translation = {_toml_list(c.t)}", ""]
    lines += ["[metadata]", "adjusted = false", "error = 0.0", ""]
    return write_text(Path(path), "\n".join(lines))


# --------------------------------------------------------------------------- CMU Panoptic
def load_panoptic(path: str | os.PathLike, units_scale: float = 1.0, image_size: Size = None,
                  names: Sequence[str] | None = None) -> list[Camera]:
    """CMU Panoptic ``calibration_<seq>.json``; ``names``: keep only these cameras (the
    file lists every VGA, HD and Kinect sensor), in that order."""
    path = Path(path)
    try:
        doc = read_json(path, "CMU Panoptic calibration")  # the one JSON reader
    except FileNotFoundError:
        raise CalibrationError(f"{path}: no such calibration file") from None
    entries = doc.get("cameras") if isinstance(doc, dict) else None
    if not isinstance(entries, list) or not entries:
        raise CalibrationError(f"{path}: no 'cameras' list")
    by_name = {str(e.get("name")): e for e in entries}
    wanted = list(by_name) if names is None else list(names)
    missing = [n for n in wanted if n not in by_name]
    if missing:
        raise CalibrationError(f"{path}: no camera(s) {missing}")
    cams = []
    for n in wanted:
        e = by_name[n]
        lacking = [k for k in ("K", "R", "t") if k not in e]
        if lacking:
            raise CalibrationError(f"{path}: camera {n!r} lacks {lacking}")
        size = _size_of(image_size, n) or e.get("resolution")
        cams.append(_camera(path, n, e["K"], e.get("distCoef", np.zeros(5)), e["R"], e["t"],
                            size, units_scale))
    return cams


def save_panoptic(cameras: Sequence[Camera], path: str | os.PathLike) -> Path:
    """A Panoptic-style ``calibration_<seq>.json`` (type "hd")."""
    doc = {"calibDataSource": "hulltrack", "cameras": [
        {"name": c.name, "type": "hd", "resolution": list(c.size), "K": c.K.tolist(),
         "distCoef": c.dist.tolist(), "R": c.R.tolist(), "t": c.t.reshape(3, 1).tolist()}
        for c in cameras]}
    return write_json(Path(path), doc)


# --------------------------------------------------------------------------- dispatch
def detect_format(paths: Sequence[str | os.PathLike]) -> str:
    """The format of a list of calibration files, from their names and contents."""
    ps = [Path(p) for p in paths]
    if not ps:
        raise CalibrationError("no calibration file given")
    for p in ps:
        if not p.is_file():
            raise CalibrationError(f"{p}: no such calibration file")
    stems = {p.stem for p in ps}
    if {"intri", "extri"} <= stems:
        return "easymocap"
    if len(ps) == 1:
        p = ps[0]
        if p.suffix == ".toml":
            return "anipose"
        if p.suffix == ".json":
            try:
                doc = json.loads(p.read_text())
            except json.JSONDecodeError as exc:
                raise CalibrationError(f"{p}: not valid JSON ({exc.msg})") from None
            cams = doc.get("cameras") if isinstance(doc, dict) else None
            return "panoptic" if isinstance(cams, list) else "hulltrack"
    if all(p.suffix in (".xml", ".yml", ".yaml") for p in ps):
        return "opencv"
    raise CalibrationError(f"cannot tell the calibration format of {[str(p) for p in ps]}; "
                           f"name it (one of {FORMATS})")


def _opencv_one_file(path: Path) -> bool:
    """Whether an OpenCV file holds several cameras (top-level maps) rather than one."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        return fs.isOpened() and any(fs.getNode(k).isMap()
                                     for k in fs.root().keys())  # noqa: SIM118
    finally:
        fs.release()


def load_cameras(paths: Sequence[str | os.PathLike], fmt: str | None = None,
                 units_scale: float = 1.0, image_size: Size = None,
                 names: Sequence[str] | None = None) -> tuple[list[Camera], str]:
    """The cameras of calibration file(s) in any of ``FORMATS`` and the format read.

    ``names`` (optional) selects and orders the cameras (Panoptic files list hundreds; an
    OpenCV file per camera takes its name from the file or its folder, as
    ``import_opencv``). ``image_size``: (w, h), or per camera name, for formats that do not
    store it. The translation is in the file's units times ``units_scale``.
    """
    ps = [Path(p) for p in paths]
    fmt = fmt or detect_format(ps)
    if fmt not in FORMATS:
        raise CalibrationError(f"unknown calibration format {fmt!r}; one of {FORMATS}")
    if fmt == "hulltrack":
        cams = load_calibration(ps[0])
        if units_scale != 1.0:
            cams = [Camera(c.name, c.K, c.dist, c.R, c.t * units_scale, c.width, c.height)
                    for c in cams]
    elif fmt == "easymocap":
        by_stem = {p.stem: p for p in ps}
        cams = load_easymocap(by_stem["intri"], by_stem["extri"], units_scale, image_size)
    elif fmt == "anipose":
        cams = load_anipose(ps[0], units_scale, image_size)
    elif fmt == "panoptic":
        return load_panoptic(ps[0], units_scale, image_size, names), fmt
    elif len(ps) == 1 and _opencv_one_file(ps[0]):
        cams = load_opencv_all(ps[0], units_scale, image_size)
    else:
        cams = import_opencv(ps, units_scale, image_size)
    if names is not None:
        have = {c.name: c for c in cams}
        missing = [n for n in names if n not in have]
        if missing:
            raise CalibrationError(f"{', '.join(map(str, ps))}: no calibration for camera(s) "
                                   f"{missing} (the file has {list(have)})")
        cams = [have[n] for n in names]
    return cams, fmt
