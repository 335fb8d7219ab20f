"""Per-frame features of a capture (``FeatureSet``) and their file, ``features.npz``.

::

    kind ()          "volume" | "shape-context" (motion.registry.FEATURE_TYPES)
    camera ()        the shape contexts' view ("" for volume descriptors)
    values           (T, 1152) raw volume descriptors            (volume)
    contexts         (T, 200, 60) shape contexts                  (shape-context)
    contours         (T, 200, 2) their edge points in ``camera``  (shape-context)
    scale            (3,) the subject scale (H, R, N) the values are in units of (a
                     subject-normalized volume descriptor; descriptors.volume.subject_scale)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hulltrack.tools.io.atomic import save_npz

__all__ = ["FeatureSet", "load_features", "save_features"]

_ARRAYS = ("values", "contexts", "contours", "scale")


@dataclass
class FeatureSet:
    """Per-frame features of a capture before any bank-specific step.

    ``volume``: ``values`` (T, 1152) raw cylindrical volume descriptors.
    ``shape-context``: ``contexts`` (T, 200, 60) shape contexts and ``contours`` (T, 200, 2)
    their edge points in ``camera``; the bag-of-features needs the bank's codebook.
    ``scale``: (3,) the subject scale (H, R, N) a subject-normalized volume descriptor is in
    units of, computed once with the features and kept with them; None otherwise.
    """

    kind: str
    values: np.ndarray | None = None
    contexts: np.ndarray | None = None
    contours: np.ndarray | None = None
    camera: str | None = None
    scale: np.ndarray | None = None

    def bof(self, codebook) -> np.ndarray:
        """(T, k) bag-of-features histograms of the shape contexts against ``codebook``."""
        return np.stack([codebook.feature(c) for c in self.contexts])

    @classmethod
    def concatenate(cls, parts: Sequence[FeatureSet]) -> FeatureSet:
        """The frames of several feature sets of one kind and camera, in order (with no
        ``scale``: each part keeps its own subject's)."""
        first = parts[0]

        def cat(attr: str) -> np.ndarray | None:
            vals = [getattr(p, attr) for p in parts]
            return None if vals[0] is None else np.concatenate(vals)

        return cls(first.kind, cat("values"), cat("contexts"), cat("contours"), first.camera)


def save_features(path: str | Path, features: FeatureSet) -> Path:
    """Write ``features`` to ``path`` (.npz, compressed), atomically."""
    arrays = {k: getattr(features, k) for k in _ARRAYS if getattr(features, k) is not None}
    return save_npz(path, kind=np.array(features.kind), camera=np.array(features.camera or ""),
                    **arrays)


def load_features(path: str | Path) -> FeatureSet:
    """Read a file written by ``save_features``."""
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in _ARRAYS if k in z.files}
        return FeatureSet(str(z["kind"]), camera=str(z["camera"]) or None, **arrays)
