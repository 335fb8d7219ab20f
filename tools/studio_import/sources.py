"""One camera's recording: a video file or a folder of images, read as RGB uint8 frames.

A container's frame count is not trusted (the UU recording claims 428 frames and decodes
426): ``FrameSource.count`` decodes every frame once. The background plate is the per-pixel
median of a background video's (or image folder's) frames, which removes people walking
through and sensor noise.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

__all__ = ["IMAGE_SUFFIXES", "FrameSource", "background_plate", "parse_camera_files"]

log = logging.getLogger(__name__)

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def parse_camera_files(specs: list[str] | None, option: str) -> dict[str, Path]:
    """``["cam1=a.avi", ...]`` -> {camera: path}, in order; errors name the option."""
    out: dict[str, Path] = {}
    for spec in specs or []:
        name, sep, path = spec.partition("=")
        if not sep or not name or not path:
            raise ValueError(f"{option} takes CAM=FILE, got {spec!r}")
        if name in out:
            raise ValueError(f"{option}: camera {name!r} given twice")
        out[name] = Path(path)
    return out


class FrameSource:
    """The frames of one camera: a video file, or the sorted images of a folder."""

    def __init__(self, path: str | Path, camera: str) -> None:
        self.path, self.camera = Path(path), camera
        if self.path.is_dir():
            self.images = sorted(p for p in self.path.iterdir()
                                 if p.suffix.lower() in IMAGE_SUFFIXES)
            if not self.images:
                raise ValueError(f"{self.path}: no images ({', '.join(IMAGE_SUFFIXES)}) for "
                                 f"camera {camera!r}")
        elif self.path.is_file():
            self.images = None
            cap = cv2.VideoCapture(str(self.path))
            ok = cap.isOpened()
            cap.release()
            if not ok:
                raise ValueError(f"{self.path}: cannot open the video of camera {camera!r}")
        else:
            raise ValueError(f"{self.path}: no such video or image folder (camera {camera!r})")
        self._count: int | None = None

    @property
    def is_video(self) -> bool:
        return self.images is None

    def claimed(self) -> int:
        """The frame count the container (or the folder) states."""
        if not self.is_video:
            return len(self.images)
        cap = cv2.VideoCapture(str(self.path))
        try:
            return max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 0)
        finally:
            cap.release()

    def frames(self, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, np.ndarray]]:
        """(index, RGB frame) for the frames in [start, stop) that decode, in order; a
        video stops at its first frame that does not decode."""
        if not self.is_video:
            for i, p in enumerate(self.images[start:stop], start):
                img = cv2.imread(str(p), cv2.IMREAD_COLOR)
                if img is None:
                    raise ValueError(f"{p}: unreadable image (frame {i} of camera "
                                     f"{self.camera!r})")
                yield i, cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
            return
        cap = cv2.VideoCapture(str(self.path))
        try:
            i = 0
            while i < start:  # grab without decoding up to the first frame asked for
                if not cap.grab():
                    return
                i += 1
            while stop is None or i < stop:
                ok, img = cap.read()
                if not ok or img is None:
                    return
                yield i, cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
                i += 1
        finally:
            cap.release()

    def count(self) -> int:
        """The number of frames that actually decode (a video is decoded once, then cached)."""
        if self._count is None:
            if self.is_video:
                cap = cv2.VideoCapture(str(self.path))
                n = 0
                while cap.grab() and cap.retrieve()[0]:
                    n += 1
                cap.release()
            else:
                n = len(self.images)
            self._count = n
            claimed = self.claimed()
            if self.is_video and claimed != n:
                log.warning("%s: the container claims %d frames, %d decode (camera %r)",
                            self.path, claimed, n, self.camera)
        return self._count

    def size(self) -> tuple[int, int]:
        """(width, height) of the first frame."""
        for _, img in self.frames(0, 1):
            return img.shape[1], img.shape[0]
        raise ValueError(f"{self.path}: no frame decodes (camera {self.camera!r})")


def background_plate(path: str | Path, camera: str, max_frames: int = 25) -> np.ndarray:
    """The per-pixel median of a background video's or folder's frames (at most
    ``max_frames``, evenly spread), (H, W, 3) uint8 RGB; a single image is its own plate."""
    path = Path(path)
    if path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES:
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise ValueError(f"{path}: unreadable background image (camera {camera!r})")
        return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    src = FrameSource(path, camera)
    n = src.count()
    if n == 0:
        raise ValueError(f"{path}: no background frame decodes (camera {camera!r})")
    keep = set(np.linspace(0, n - 1, min(n, max_frames)).round().astype(int).tolist())
    stack = np.stack([img for i, img in src.frames() if i in keep])
    return np.median(stack, axis=0).round().astype(np.uint8)
