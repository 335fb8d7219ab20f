"""Studio captures on disk: the capture directory of DESIGN.md ("Formats"), read lazily.

Layout::

    capture.json                      format_version, fps, n_frames, cameras, subject, labels
    calibration.json                  tools/io/calibration.py
    backgrounds/<cam>.png             the empty studio
    frames/<cam>/<frame:06d>.png      or one video file per camera: frames/<cam>.avi | .mp4
    truth/silhouettes/<cam>/<frame:06d>.png   exact silhouettes (synthetic captures only)
    mocap/motion.npz                  ground truth Motion (motion/skeleton.py save_motion)
    derived/<stage>-<hash>/           cached results keyed by settings and inputs (tools/cache.py)

``Capture`` reads one image at a time (a long session never has to fit in memory); video files
are decoded sequentially with ``cv2.VideoCapture``, seeking only on a jump. ``CaptureWriter``
writes into a temporary sibling folder that is renamed into place on success, so a failed or
interrupted write leaves nothing behind. Images are RGB uint8 in memory (OpenCV's BGR only on
disk).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import re
import shutil
import struct
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Self

import cv2
import numpy as np

from hulltrack.motion.skeleton import Motion
from hulltrack.recon.camera import Camera
from hulltrack.tools.io.atomic import temp_name
from hulltrack.tools.io.calibration import load_calibration, save_calibration
from hulltrack.tools.io.errors import UserError
from hulltrack.tools.io.jsonio import JSONFileError, canonical, read_json, to_jsonable, write_json
from hulltrack.tools.io.motion_file import load_motion, save_motion

FORMAT_VERSION = 1
VIDEO_SUFFIXES = (".avi", ".mp4", ".mkv", ".mov")
_CODECS = {".avi": "FFV1", ".mkv": "FFV1", ".mp4": "mp4v"}  # FFV1 is lossless
_STAGE = re.compile(r"^[A-Za-z0-9_.]+$")


class CaptureError(UserError):
    """A capture directory that is missing something or disagrees with itself."""


def frame_name(i: int) -> str:
    """File name of frame i in a PNG sequence."""
    return f"{int(i):06d}.png"


def _png_size(path: Path) -> tuple[int, int] | None:
    """(width, height) from a PNG header, or None when the file is not a PNG."""
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except OSError:
        return None
    if len(head) < 24 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
        return None
    return struct.unpack(">II", head[16:24])


def _read_rgb(path: Path, what: str) -> np.ndarray:
    if not path.is_file():
        raise CaptureError(f"{path}: missing ({what})")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise CaptureError(f"{path}: unreadable image ({what})")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def check_meta(meta, path: Path) -> None:
    """capture.json against its schema (module docstring); every error names the file and
    the key. Keys this reader does not know are left alone (a newer writer's extras)."""
    def bad(key: str, want: str) -> CaptureError:
        got = meta.get(key) if isinstance(meta, dict) else meta
        return CaptureError(f"{path}: {key!r} must be {want}, got {json.dumps(got)[:60]}")

    if not isinstance(meta, dict):
        raise CaptureError(f"{path}: expected a JSON object, got {type(meta).__name__}")
    for key in ("format_version", "fps", "n_frames", "cameras"):
        if key not in meta:
            raise CaptureError(f"{path}: missing {key!r}")
    if not _is_int(meta["format_version"]) or meta["format_version"] < 1:
        raise bad("format_version", "a whole number >= 1")
    if meta["format_version"] > FORMAT_VERSION:
        raise CaptureError(f"{path}: format_version {meta['format_version']} is newer than "
                           f"this reader ({FORMAT_VERSION})")
    if not (_is_number(meta["fps"]) and meta["fps"] > 0):
        raise bad("fps", "a finite number > 0")
    if not (_is_int(meta["n_frames"]) and meta["n_frames"] >= 0):
        raise bad("n_frames", "a whole number >= 0")
    names = meta["cameras"]
    if not (isinstance(names, list) and names and all(isinstance(n, str) and n for n in names)):
        raise bad("cameras", "a non-empty list of camera names")
    if len(set(names)) != len(names):
        raise bad("cameras", "a list of unique camera names")
    if not isinstance(meta.get("subject", ""), str):
        raise bad("subject", "a string")
    labels = meta.get("labels")
    if labels is not None:
        if not (isinstance(labels, list) and all(isinstance(a, str) for a in labels)):
            raise bad("labels", "null or a list of action names, one per frame")
        if len(labels) != meta["n_frames"]:
            raise CaptureError(f"{path}: 'labels' has {len(labels)} entries for "
                               f"{meta['n_frames']} frames")
    if meta.get("frames", "png") not in ("png", "video"):
        raise bad("frames", '"png" or "video"')
    if "volume" in meta:
        vol = meta["volume"]
        if not (isinstance(vol, list) and len(vol) == 2
                and all(isinstance(c, list) and len(c) == 3 and all(map(_is_number, c))
                        for c in vol)):
            raise bad("volume", "[[xmin, ymin, zmin], [xmax, ymax, zmax]] (finite metres)")
        if not all(a < b for a, b in zip(*vol)):
            raise bad("volume", "a box with min < max on every axis")


def settings_key(settings: dict) -> str:
    """Canonical JSON of a settings dict (sorted keys), the text that is hashed."""
    return canonical(settings)


class _Video:
    """Lazy sequential reader of one camera's video file."""

    def __init__(self, path: Path, camera: str) -> None:
        self.path, self.camera = path, camera
        self._cap: cv2.VideoCapture | None = None
        self._next = 0

    def _open(self) -> cv2.VideoCapture:
        if self._cap is None:
            cap = cv2.VideoCapture(str(self.path))
            if not cap.isOpened():
                raise CaptureError(f"{self.path}: cannot open the video of camera {self.camera!r}")
            self._cap, self._next = cap, 0
        return self._cap

    def size(self) -> tuple[int, int]:
        cap = self._open()
        return int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))

    def count(self) -> int:
        """The container's frame count (0 when it does not say)."""
        return max(int(self._open().get(cv2.CAP_PROP_FRAME_COUNT)), 0)

    def read(self, i: int) -> np.ndarray:
        cap = self._open()
        if i != self._next:
            cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, img = cap.read()
        if not ok or img is None:
            self._next = -1
            raise CaptureError(f"{self.path}: cannot decode frame {i} of camera {self.camera!r}")
        self._next = i + 1
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class Capture:
    """A capture directory, read lazily (use ``Capture.open``).

    Attributes
    ----------
    root : Path
    cameras : list of Camera, in the order of capture.json
    camera_names : list of str
    fps : float
    n_frames : int
    subject : str
    labels : list of str or None (per-frame action labels)
    meta : dict, the whole capture.json
    """

    def __init__(self, root: Path, meta: dict, cameras: list[Camera],
                 sources: dict[str, Path | _Video]) -> None:
        self.root = root
        self.meta = meta
        self.cameras = cameras
        self.camera_names = [c.name for c in cameras]
        self.fps = float(meta["fps"])
        self.n_frames = int(meta["n_frames"])
        self.subject = str(meta.get("subject", ""))
        self.labels: list[str] | None = meta.get("labels")
        self._sources = sources
        self._by_name = {c.name: c for c in cameras}
        self._motion: Motion | None = None
        self._motion_loaded = False

    # ------------------------------------------------------------------ opening
    @classmethod
    def open(cls, root: str | Path) -> Capture:
        """Open a capture directory, checking its metadata, calibration and camera folders.

        Raises
        ------
        CaptureError
            No capture.json / calibration.json, bad metadata, a camera without calibration or
            without frames, or a first frame whose size differs from the calibration.
        """
        root = Path(root)
        mpath = root / "capture.json"
        if not mpath.is_file():
            raise CaptureError(f"{root}: not a capture directory (no capture.json)")
        try:
            meta = read_json(mpath, "capture metadata")
        except JSONFileError as exc:
            raise CaptureError(str(exc)) from None
        except OSError as exc:
            raise CaptureError(f"{mpath}: unreadable ({exc.strerror})") from None
        check_meta(meta, mpath)
        names = list(meta["cameras"])
        cpath = root / "calibration.json"
        if not cpath.is_file():
            raise CaptureError(f"{root}: missing calibration.json")
        calib = {c.name: c for c in load_calibration(cpath)}
        missing = [n for n in names if n not in calib]
        if missing:
            raise CaptureError(f"{cpath}: no calibration for camera(s) {missing}")
        cameras = [calib[n] for n in names]
        sources: dict[str, Path | _Video] = {}
        for cam in cameras:
            folder = root / "frames" / cam.name
            videos = [root / "frames" / f"{cam.name}{s}" for s in VIDEO_SUFFIXES]
            video = next((v for v in videos if v.is_file()), None)
            if folder.is_dir():
                sources[cam.name] = folder
                size = _png_size(folder / frame_name(0)) if meta["n_frames"] else None
                where = folder / frame_name(0)
            elif video is not None:
                src = _Video(video, cam.name)
                sources[cam.name] = src
                size, where = src.size(), video
                if 0 < src.count() < int(meta["n_frames"]):
                    raise CaptureError(f"{video}: camera {cam.name!r} has {src.count()} frames, "
                                       f"capture.json says {meta['n_frames']}")
            else:
                raise CaptureError(
                    f"{root}: camera {cam.name!r} has no frames (expected frames/{cam.name}/ "
                    f"or frames/{cam.name}.avi|.mp4)")
            if size is not None and size != cam.size:
                raise CaptureError(
                    f"{where}: frame 0 of camera {cam.name!r} is {size[0]}x{size[1]} but "
                    f"calibration.json says {cam.width}x{cam.height}")
        return cls(root, meta, cameras, sources)

    def close(self) -> None:
        """Release open video files."""
        for src in self._sources.values():
            if isinstance(src, _Video):
                src.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __len__(self) -> int:
        return self.n_frames

    def __repr__(self) -> str:
        return (f"Capture({str(self.root)!r}, {len(self.cameras)} cameras, {self.n_frames} frames "
                f"at {self.fps:g} fps)")

    # ------------------------------------------------------------------ reading
    @property
    def calibration_path(self) -> Path:
        """The capture's calibration.json."""
        return self.root / "calibration.json"

    def camera(self, name: str) -> Camera:
        """The calibrated camera called ``name``."""
        try:
            return self._by_name[name]
        except KeyError:
            raise CaptureError(f"{self.root}: no camera {name!r} (cameras: {self.camera_names})") from None

    def _check_index(self, i: int) -> int:
        i = int(i)
        if not 0 <= i < self.n_frames:
            raise CaptureError(f"{self.root}: frame {i} out of range (0..{self.n_frames - 1})")
        return i

    def _check_size(self, img: np.ndarray, cam: Camera, where: Path, what: str) -> np.ndarray:
        h, w = img.shape[:2]
        if (w, h) != cam.size:
            raise CaptureError(f"{where}: {what} of camera {cam.name!r} is {w}x{h} but "
                               f"calibration.json says {cam.width}x{cam.height}")
        return img

    def image(self, i: int, cam: str) -> np.ndarray:
        """Frame i of one camera: (H, W, 3) uint8 RGB."""
        i = self._check_index(i)
        camera = self.camera(cam)
        src = self._sources[cam]
        if isinstance(src, _Video):
            return self._check_size(src.read(i), camera, src.path, f"frame {i}")
        path = src / frame_name(i)
        img = _read_rgb(path, f"frame {i} of camera {cam!r}")
        return self._check_size(img, camera, path, f"frame {i}")

    def frame(self, i: int) -> dict[str, np.ndarray]:
        """Frame i of every camera, {name: (H, W, 3) uint8 RGB}."""
        return {n: self.image(i, n) for n in self.camera_names}

    def frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, dict[str, np.ndarray]]]:
        """Iterate (i, frame(i)) over [start, stop), one frame in memory at a time."""
        stop = self.n_frames if stop is None else min(stop, self.n_frames)
        for i in range(start, stop):
            yield i, self.frame(i)

    def background_path(self, cam: str) -> Path:
        """The file of the background plate of one camera."""
        return self.root / "backgrounds" / f"{self.camera(cam).name}.png"

    def frame_files(self, cam: str) -> list[Path]:
        """The files the frames of one camera are read from: one PNG per frame, in order, or
        the camera's one video file (what a cache fingerprints)."""
        self.camera(cam)
        src = self._sources[cam]
        if isinstance(src, _Video):
            return [src.path]
        return [src / frame_name(i) for i in range(self.n_frames)]

    def background(self, cam: str) -> np.ndarray:
        """The background plate of one camera: (H, W, 3) uint8 RGB."""
        camera = self.camera(cam)
        path = self.background_path(cam)
        img = _read_rgb(path, f"background of camera {cam!r}")
        return self._check_size(img, camera, path, "background")

    def has_truth(self) -> bool:
        """Whether the capture carries exact silhouettes (synthetic captures)."""
        return (self.root / "truth" / "silhouettes").is_dir()

    def true_silhouette(self, i: int, cam: str) -> np.ndarray | None:
        """The exact silhouette of frame i of one camera (bool (H, W)), None without truth."""
        if not self.has_truth():
            return None
        i = self._check_index(i)
        camera = self.camera(cam)
        path = self.root / "truth" / "silhouettes" / cam / frame_name(i)
        if not path.is_file():
            raise CaptureError(f"{path}: missing (true silhouette of frame {i}, camera {cam!r})")
        m = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise CaptureError(f"{path}: unreadable (true silhouette of frame {i}, camera {cam!r})")
        return self._check_size(m, camera, path, f"true silhouette {i}") > 127

    def motion(self) -> Motion | None:
        """The mocap ground truth (one pose per frame), None when the capture has none."""
        if not self._motion_loaded:
            path = self.root / "mocap" / "motion.npz"
            self._motion = load_motion(path) if path.is_file() else None
            self._motion_loaded = True
        return self._motion

    # ------------------------------------------------------------------ derived results
    def derived(self, stage: str, settings: dict) -> Path:
        """The cache folder of a derived result: ``derived/<stage>-<hash of settings>/``.

        The hash is the first 12 hex digits of the SHA-256 of the settings' canonical JSON
        (sorted keys); the folder is created and holds ``settings.json``.
        """
        if not _STAGE.match(stage):
            raise ValueError(f"stage name {stage!r} must be letters, digits, '_' or '.'")
        key = settings_key(settings)
        h = hashlib.sha256(key.encode()).hexdigest()[:12]
        folder = self.root / "derived" / f"{stage}-{h}"
        folder.mkdir(parents=True, exist_ok=True)
        spath = folder / "settings.json"
        if spath.is_file():
            try:
                old = settings_key(json.loads(spath.read_text()))
            except json.JSONDecodeError:
                old = None
            if old is not None and old != key:
                raise CaptureError(f"{spath}: holds other settings than its hash says")
            if old is not None:
                return folder
        try:
            write_json(spath, json.loads(key))
        except BaseException:
            with contextlib.suppress(OSError):  # a full disk leaves no empty entry behind
                folder.rmdir()
            raise
        return folder


def _free_space(folder: Path) -> str:
    """'N MB free on its disk', or that the folder is gone."""
    try:
        return f"{shutil.disk_usage(folder).free / 1e6:.0f} MB free on its disk"
    except OSError:
        return f"{folder} is gone"


class CaptureWriter:
    """Writes a capture directory atomically (context manager).

    Parameters
    ----------
    root : the capture directory to create
    cameras : the calibrated rig (written to calibration.json)
    fps : frame rate
    subject : subject name
    labels : per-frame action labels (may also be set later via ``.labels``)
    video : None for PNG sequences, or ".avi" (lossless FFV1) / ".mp4" (mp4v) for one video
        file per camera (frames must then be written in order)
    overwrite : replace an existing directory (only once the new one is complete)
    metadata : extra capture.json entries (e.g. "volume", "synthetic")
    png_compression : zlib level of the PNGs (0-9; 1 is fast; the PNGs use the SUB filter and
        Huffman-only coding, lossless as always)
    workers : threads encoding images in the background (0: write inline)

    Everything goes into a hidden temporary sibling folder; on a clean exit the capture is
    checked (every camera has frames 0..N-1, backgrounds, truth and mocap complete if present,
    labels of length N) and renamed into place; on an exception the folder is removed.
    """

    def __init__(self, root: str | Path, cameras: list[Camera], fps: float,
                 subject: str = "subject", labels: list[str] | None = None, *,
                 video: str | None = None, overwrite: bool = False,
                 metadata: dict | None = None, png_compression: int = 1,
                 workers: int = 2) -> None:
        self.root = Path(root)
        names = [c.name for c in cameras]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"camera names must be unique and non-empty, got {names}")
        bad = [n for n in names if not re.match(r"^[A-Za-z0-9_.-]+$", n)]
        if bad:
            raise ValueError(f"camera names {bad} are not usable as file names")
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if video is not None and video not in _CODECS:
            raise ValueError(f"video must be None or one of {sorted(_CODECS)}, got {video!r}")
        if self.root.exists() and not overwrite:
            raise FileExistsError(f"{self.root}: exists (pass overwrite=True to replace it)")
        self.cameras = list(cameras)
        self._cam = {c.name: c for c in cameras}
        self.fps = float(fps)
        self.subject = subject
        self.labels = None if labels is None else list(labels)
        self.video = video
        self.overwrite = overwrite
        self.metadata = dict(metadata or {})
        # sensor noise defeats LZ matching: the SUB filter with Huffman coding alone is twice
        # as fast as zlib's default and no larger on camera images
        self._png = [cv2.IMWRITE_PNG_COMPRESSION, int(png_compression),
                     cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB,
                     cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
        self._workers = int(workers)
        self._tmp: Path | None = None
        self._frames: dict[str, set[int]] = {n: set() for n in names}
        self._truth: dict[str, set[int]] = {n: set() for n in names}
        self._backgrounds: set[str] = set()
        self._motion: Motion | None = None
        self._videos: dict[str, cv2.VideoWriter] = {}
        self._pool: ThreadPoolExecutor | None = None
        self._pending: list[Future] = []

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._tmp is None:  # already closed or aborted inside the block
            return
        if exc_type is not None:
            self.abort()
        else:
            self.close()

    def open(self) -> None:
        """Create the temporary folder (done by ``with``)."""
        if self._tmp is not None:
            return
        self.root.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = temp_name(self.root)  # a name sweep_stale knows, if the process is killed
        self._tmp.mkdir()
        for name in self._frames:
            if self.video is None:
                (self._tmp / "frames" / name).mkdir(parents=True)
        (self._tmp / "frames").mkdir(exist_ok=True)
        if self._workers > 0:
            self._pool = ThreadPoolExecutor(self._workers, thread_name_prefix="capture-writer")

    @property
    def temp_dir(self) -> Path | None:
        """The folder being written (None before ``open`` and after close / abort)."""
        return self._tmp

    def _need_open(self) -> Path:
        if self._tmp is None:
            raise RuntimeError("CaptureWriter is not open (use it as a context manager)")
        return self._tmp

    def _drain(self, limit: int) -> None:
        """Wait until at most ``limit`` image writes are pending; re-raise their errors."""
        keep = []
        for f in self._pending:
            if f.done():
                f.result()
            else:
                keep.append(f)
        self._pending = keep
        while len(self._pending) > limit:
            self._pending.pop(0).result()

    def _submit(self, fn, *args) -> None:
        if self._pool is None:
            fn(*args)
            return
        self._drain(8 * self._workers)
        self._pending.append(self._pool.submit(fn, *args))

    @staticmethod
    def _imwrite(path: Path, img: np.ndarray, params: list[int]) -> None:
        if not cv2.imwrite(str(path), img, params):
            # OpenCV gives no errno: say how much room is left, the usual cause
            raise OSError(f"{path}: could not be written ({_free_space(path.parent)})")

    def _check_rgb(self, cam: str, rgb: np.ndarray, what: str) -> np.ndarray:
        if cam not in self._cam:
            raise ValueError(f"unknown camera {cam!r}; the rig has {list(self._cam)}")
        rgb = np.asarray(rgb)
        c = self._cam[cam]
        if rgb.dtype != np.uint8 or rgb.shape != (c.height, c.width, 3):
            raise ValueError(f"{what} of camera {cam!r} must be uint8 ({c.height}, {c.width}, 3), "
                             f"got {rgb.dtype} {rgb.shape}")
        return rgb

    # ------------------------------------------------------------------ writing
    def write_image(self, i: int, cam: str, rgb: np.ndarray) -> None:
        """Frame i of one camera ((H, W, 3) uint8 RGB)."""
        tmp = self._need_open()
        i = int(i)
        if i < 0:
            raise ValueError(f"frame index must be >= 0, got {i}")
        rgb = self._check_rgb(cam, rgb, f"frame {i}")
        bgr = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        if self.video is None:
            self._submit(self._imwrite, tmp / "frames" / cam / frame_name(i), bgr, self._png)
        else:
            if i != len(self._frames[cam]):
                raise ValueError(f"video capture: frame {i} of camera {cam!r} written out of order "
                                 f"(expected {len(self._frames[cam])})")
            if cam not in self._videos:
                c = self._cam[cam]
                path = tmp / "frames" / f"{cam}{self.video}"
                vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*_CODECS[self.video]),
                                     self.fps, (c.width, c.height))
                if not vw.isOpened():
                    raise OSError(f"{path}: cannot open a {_CODECS[self.video]} video writer")
                self._videos[cam] = vw
            self._videos[cam].write(bgr)
        self._frames[cam].add(i)

    def write_frame(self, i: int, images: dict[str, np.ndarray]) -> None:
        """Frame i of several cameras, {name: (H, W, 3) uint8 RGB}."""
        for cam, rgb in images.items():
            self.write_image(i, cam, rgb)

    def write_background(self, cam: str, rgb: np.ndarray) -> None:
        """The background plate of one camera."""
        tmp = self._need_open()
        rgb = self._check_rgb(cam, rgb, "background")
        (tmp / "backgrounds").mkdir(exist_ok=True)
        self._submit(self._imwrite, tmp / "backgrounds" / f"{cam}.png",
                     cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), self._png)
        self._backgrounds.add(cam)

    def write_true_silhouette(self, i: int, cam: str, mask: np.ndarray) -> None:
        """The exact silhouette of frame i of one camera (bool (H, W))."""
        tmp = self._need_open()
        if cam not in self._cam:
            raise ValueError(f"unknown camera {cam!r}; the rig has {list(self._cam)}")
        c = self._cam[cam]
        mask = np.asarray(mask)
        if mask.shape != (c.height, c.width):
            raise ValueError(f"true silhouette {i} of camera {cam!r} must be ({c.height}, "
                             f"{c.width}), got {mask.shape}")
        folder = tmp / "truth" / "silhouettes" / cam
        folder.mkdir(parents=True, exist_ok=True)
        self._submit(self._imwrite, folder / frame_name(i), (mask > 0).astype(np.uint8) * 255,
                     [cv2.IMWRITE_PNG_BILEVEL, 1])  # 1-bit PNG; reads back as 0 / 255
        self._truth[cam].add(int(i))

    def write_true_silhouettes(self, i: int, masks: dict[str, np.ndarray]) -> None:
        """The exact silhouettes of frame i, {name: bool (H, W)}."""
        for cam, m in masks.items():
            self.write_true_silhouette(i, cam, m)

    def write_motion(self, motion: Motion) -> None:
        """The mocap ground truth (one pose per frame; checked against the frames at close)."""
        self._need_open()
        self._motion = motion

    # ------------------------------------------------------------------ finishing
    def _n_frames(self) -> int:
        counts = {n: len(s) for n, s in self._frames.items()}
        n = max((max(s) + 1 for s in self._frames.values() if s), default=0)
        incomplete = {cam: sorted(set(range(n)) - s)[:5] for cam, s in self._frames.items()
                      if len(s) != n}
        if incomplete:
            raise CaptureError(f"{self.root}: frames missing (first few per camera): {incomplete}; "
                               f"frame counts {counts}")
        return n

    def close(self) -> Path:
        """Check, finish and rename the capture into place; returns its path."""
        tmp = self._need_open()
        try:
            self._drain(0)
            for vw in self._videos.values():
                vw.release()
            self._videos.clear()
            n = self._n_frames()
            if self._backgrounds and self._backgrounds != set(self._cam):
                raise CaptureError(f"{self.root}: backgrounds missing for "
                                   f"{sorted(set(self._cam) - self._backgrounds)}")
            if any(self._truth.values()):
                bad = {cam: len(s) for cam, s in self._truth.items() if s != set(range(n))}
                if bad:
                    raise CaptureError(f"{self.root}: true silhouettes incomplete ({bad} of {n})")
            if self.labels is not None and len(self.labels) != n:
                raise CaptureError(f"{self.root}: {len(self.labels)} labels for {n} frames")
            if self._motion is not None:
                if len(self._motion) != n:
                    raise CaptureError(f"{self.root}: mocap has {len(self._motion)} frames, the "
                                       f"capture {n}")
                (tmp / "mocap").mkdir(exist_ok=True)
                save_motion(self._motion, tmp / "mocap" / "motion.npz")
            save_calibration(self.cameras, tmp / "calibration.json")
            meta = {
                "format_version": FORMAT_VERSION,
                "fps": self.fps,
                "n_frames": n,
                "cameras": [c.name for c in self.cameras],
                "subject": self.subject,
                "labels": self.labels,
                "frames": "png" if self.video is None else "video",
            }
            meta.update({k: v for k, v in self.metadata.items() if k not in meta})
            # one top-level key per line, each value compact (labels can be long)
            lines = [f"  {json.dumps(k)}: {json.dumps(to_jsonable(v))}" for k, v in meta.items()]
            (tmp / "capture.json").write_text("{\n" + ",\n".join(lines) + "\n}\n")
            self._commit(tmp)
        except BaseException:
            self.abort()
            raise
        finally:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
                self._pool = None
        self._tmp = None
        return self.root

    def _commit(self, tmp: Path) -> None:
        old = None
        if self.root.exists():
            if not self.overwrite:
                raise FileExistsError(f"{self.root}: appeared while writing; not replaced")
            old = temp_name(self.root)
            self.root.rename(old)
        tmp.rename(self.root)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)

    def abort(self) -> None:
        """Drop everything written so far (done by ``with`` on an exception)."""
        for vw in self._videos.values():
            vw.release()
        self._videos.clear()
        if self._pool is not None:
            for f in self._pending:
                f.cancel()
            self._pool.shutdown(wait=True)
            self._pool = None
        self._pending = []
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None
