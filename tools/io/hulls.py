"""The hulls of a capture (``HullSet``) and their file, ``hulls.npz`` in the hull cache entry.

A hull is stored sparsely, as the linear indices (C order of the grid's shape) of its occupied
and of its surface voxels; all frames' indices are concatenated into one array with offsets::

    origin (3,)  voxel ()  shape (3,)            the grid (recon.hull.Grid)
    body, body_offsets                           occupied voxels of frame k:
                                                 body[body_offsets[k]:body_offsets[k + 1]]
    surface, surface_offsets                     surface voxels, likewise
    bad_frames ()                                JSON {frame: error message} (skipped frames)
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hulltrack.tools.io.atomic import save_npz

__all__ = ["HullSet", "load_hulls", "save_hulls"]


@dataclass
class HullSet:
    """The hulls of all frames of a capture, stored sparsely as linear voxel indices.

    Attributes
    ----------
    origin, voxel, shape : the grid (origin = min corner of voxel (0, 0, 0), as recon.hull.Grid)
    body, surface : per frame the linear indices of occupied / surface voxels
    bad_frames : frames skipped (``--skip-bad-frames``) with their error messages
    """

    origin: np.ndarray
    voxel: float
    shape: tuple[int, int, int]
    body: list[np.ndarray]
    surface: list[np.ndarray]
    bad_frames: dict[int, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.body)

    def points(self, idx: np.ndarray) -> np.ndarray:
        """(N, 3) world centres of the voxels with linear indices ``idx`` on this grid."""
        ijk = np.column_stack(np.unravel_index(idx, self.shape))
        return self.origin + (ijk + 0.5) * self.voxel

    def body_points(self, i: int) -> np.ndarray:
        """(N, 3) world centres of the occupied voxels of frame i."""
        return self.points(self.body[i])

    def surface_points(self, i: int) -> np.ndarray:
        """(N, 3) world centres of the surface voxels of frame i."""
        return self.points(self.surface[i])

    @classmethod
    def empty(cls, origin: np.ndarray, voxel: float, shape: tuple[int, int, int]) -> HullSet:
        """No frames yet, on the grid (origin, voxel, shape)."""
        return cls(np.asarray(origin, float), float(voxel), tuple(int(n) for n in shape), [], [])

    @classmethod
    def concatenate(cls, parts: Sequence[HullSet]) -> HullSet:
        """The frames of several hull sets of one grid, in order (the clips of one action)."""
        first = parts[0]
        return cls(first.origin, first.voxel, first.shape,
                   [b for p in parts for b in p.body], [s for p in parts for s in p.surface])


def _pack(lists: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    offsets = np.cumsum([0] + [len(a) for a in lists])
    flat = np.concatenate(lists) if lists else np.zeros(0, np.int64)
    return flat.astype(np.int64), offsets


def _unpack(flat: np.ndarray, offsets: np.ndarray) -> list[np.ndarray]:
    return [flat[offsets[k]:offsets[k + 1]] for k in range(len(offsets) - 1)]


def save_hulls(path: str | Path, hulls: HullSet) -> Path:
    """Write ``hulls`` to ``path`` (.npz, compressed), atomically."""
    bflat, boff = _pack(hulls.body)
    sflat, soff = _pack(hulls.surface)
    bad = json.dumps({str(k): v for k, v in hulls.bad_frames.items()})
    return save_npz(path, origin=hulls.origin, voxel=np.array(hulls.voxel),
                    shape=np.array(hulls.shape), body=bflat, body_offsets=boff, surface=sflat,
                    surface_offsets=soff, bad_frames=np.array(bad))


def load_hulls(path: str | Path) -> HullSet:
    """Read a file written by ``save_hulls``."""
    with np.load(path, allow_pickle=False) as z:
        return HullSet(z["origin"], float(z["voxel"]), tuple(int(s) for s in z["shape"]),
                       _unpack(z["body"], z["body_offsets"]),
                       _unpack(z["surface"], z["surface_offsets"]),
                       {int(k): v for k, v in json.loads(str(z["bad_frames"])).items()})
