"""The extracted silhouettes of a reconstruction: ``<folder>/<cam>/<frame:06d>.png``.

One PNG per view and frame (0 / 255), written atomically beside the hulls of the same cache
entry, so that the shape contexts (and a recording of a cached reconstruction) read exactly
the masks that were carved.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np

from hulltrack.tools.io.atomic import write_image
from hulltrack.tools.io.capture import frame_name

__all__ = ["load_silhouette", "save_silhouettes", "silhouette_path"]


def silhouette_path(folder: str | Path, frame: int, camera: str) -> Path:
    """Where the silhouette of ``frame`` in ``camera`` lies under ``folder``."""
    return Path(folder) / camera / frame_name(frame)


def save_silhouettes(folder: str | Path, frame: int, masks: Mapping[str, np.ndarray]) -> None:
    """Write the silhouettes of one frame, {camera: bool (H, W)}, each atomically."""
    for name, mask in masks.items():
        path = silhouette_path(folder, frame, name)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_image(path, np.asarray(mask, np.uint8) * 255)


def load_silhouette(folder: str | Path, frame: int, camera: str) -> np.ndarray:
    """The silhouette of ``frame`` in ``camera`` (bool (H, W)).

    Raises
    ------
    FileNotFoundError
        When it is missing or unreadable (the message names the file, frame and camera).
    """
    path = silhouette_path(folder, frame, camera)
    img = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FileNotFoundError(f"{path}: silhouette of frame {frame}, camera {camera} missing; "
                                "run `hulltrack reconstruct --force`")
    return img > 127
