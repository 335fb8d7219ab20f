"""The per-frame stages of a capture, pure: arrays in, per-frame results out.

Each stage is a generator of one small record per frame; it reads no file, writes none, and
neither logs nor prints. The edges (tools/pipeline.py) feed them frames, pass their results
through the cache and the observers and collect them (``collect_*``); ``replay_*`` turns a
collected (cached) result back into its per-frame records for observers.

- ``carve_frames``: silhouettes (background subtraction) and the visual hull of each frame
  (recon/; issue 3), sparse as linear voxel indices.
- ``volume_frames``: the cylindrical volume descriptor of each hull (Sec. 5.1, issue 4).
- ``shape_context_frames``: contour points and shape contexts of one view's silhouettes.
- ``hull_evidence`` / ``frames_without_evidence``: which frames' hulls are empty, fill the
  grid or touch the volume's boundary, and which frames have nothing to track (issue 13); the
  edges warn and refuse on them.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from hulltrack.descriptors.shape_context import contour_points, shape_contexts
from hulltrack.descriptors.volume import (
    DEFAULT_VOLUME_NORM,
    SCALE_RULES,
    norm_kwargs,
    subject_scale,
    volume_descriptor,
)
from hulltrack.recon.camera import Camera
from hulltrack.recon.hull import Carver, Grid, carve_open3d, surface_voxels
from hulltrack.recon.silhouette import SilhouetteConfig, extract_silhouette
from hulltrack.tools.io.features import FeatureSet
from hulltrack.tools.io.hulls import HullSet
from hulltrack.tools.recon_settings import ReconSettings

__all__ = ["FULL_FRACTION", "FeatureFrame", "HullEvidence", "HullFrame", "carve_frames",
           "collect_features", "collect_hulls", "frames_without_evidence", "hull_evidence",
           "hull_scale", "replay_features", "replay_hulls", "shape_context_frames",
           "volume_frames"]


# --------------------------------------------------------------------------- hulls
@dataclass
class HullFrame:
    """One frame's reconstruction.

    Attributes
    ----------
    index : frame number
    body, surface : linear voxel indices (C order of the grid) of the occupied / surface voxels
    masks : {camera: bool (H, W)} the silhouettes carved (None when replayed or bad)
    images : {camera: (H, W, 3) uint8} the frame's images (None when replayed or bad)
    error : why the frame was skipped (``skip_bad_frames``), None for a good frame
    """

    index: int
    body: np.ndarray
    surface: np.ndarray
    masks: dict[str, np.ndarray] | None = None
    images: dict[str, np.ndarray] | None = None
    error: str | None = None


def carve_frames(frames: Iterable[tuple[int, Mapping[str, np.ndarray] | None, str | None]],
                 cameras: Sequence[Camera], backgrounds: Mapping[str, np.ndarray], grid: Grid,
                 settings: ReconSettings) -> Iterator[HullFrame]:
    """Silhouettes and visual hull of each frame.

    Parameters
    ----------
    frames : (index, {camera: RGB image} or None, error or None) per frame; a frame without
        images (a bad frame skipped by the caller) gives an empty hull carrying its error.
    cameras : the calibrated views, in the order the carver uses them
    backgrounds : {camera: RGB background plate}
    grid : the voxel grid of the capture volume
    settings : backend, tolerance and colour cue

    Yields
    ------
    HullFrame per frame, in order.
    """
    names = [c.name for c in cameras]
    carver = Carver(cameras, grid) if settings.backend == "fast" else None
    sil_config = SilhouetteConfig(use_color=settings.use_color)
    empty = np.zeros(0, np.int64)
    for i, images, error in frames:
        if images is None:
            yield HullFrame(i, empty, empty, error=error)
            continue
        masks = {n: extract_silhouette(images[n], backgrounds[n], sil_config) for n in names}
        if carver is not None:
            occ = carver.carve([masks[n] for n in names], tolerance=settings.tolerance)
        else:
            occ = carve_open3d([masks[n] for n in names], cameras, grid,
                               tolerance=settings.tolerance)
        yield HullFrame(i, np.flatnonzero(occ), np.flatnonzero(surface_voxels(occ)), masks,
                        dict(images))


def collect_hulls(frames: Iterable[HullFrame], grid: Grid) -> HullSet:
    """The HullSet of a stream of HullFrames on ``grid`` (images and masks are dropped)."""
    hulls = HullSet.empty(grid.origin, grid.voxel, grid.shape)
    for f in frames:
        hulls.body.append(f.body)
        hulls.surface.append(f.surface)
        if f.error is not None:
            hulls.bad_frames[f.index] = f.error
    return hulls


def replay_hulls(hulls: HullSet) -> Iterator[HullFrame]:
    """The HullFrames of a collected HullSet (without images and masks)."""
    for i in range(len(hulls)):
        yield HullFrame(i, hulls.body[i], hulls.surface[i], error=hulls.bad_frames.get(i))


@dataclass(frozen=True)
class HullEvidence:
    """What the hulls of a capture say about the subject being seen (issue 13).

    Attributes
    ----------
    n_frames : frames looked at
    empty : frames whose hull has no voxel (no subject in some view, or a skipped frame)
    full : frames whose hull fills more than ``FULL_FRACTION`` of the grid (the views do not
        carve: a volume they do not see, a tolerance too high)
    boundary : frames whose hull touches a side or the top of the volume (the subject leaves
        it; the floor, where the feet stand, does not count)
    """

    n_frames: int
    empty: tuple[int, ...]
    full: tuple[int, ...]
    boundary: tuple[int, ...]

    @property
    def ok(self) -> bool:
        return not (self.empty or self.full or self.boundary)


FULL_FRACTION = 0.5


def hull_evidence(hulls: HullSet, full_fraction: float = FULL_FRACTION) -> HullEvidence:
    """The empty, overfull and boundary-touching hulls of a HullSet (``HullEvidence``)."""
    n = len(hulls)
    counts = np.array([len(b) for b in hulls.body], dtype=np.int64)
    shape = np.asarray(hulls.shape)
    touching = np.zeros(n, dtype=bool)
    if counts.sum():
        idx = np.concatenate(hulls.body)
        frame = np.repeat(np.arange(n), counts)
        i, j, k = np.unravel_index(idx, hulls.shape)
        edge = (i == 0) | (i == shape[0] - 1) | (j == 0) | (j == shape[1] - 1) | (k == shape[2] - 1)
        touching = np.bincount(frame, weights=edge, minlength=n) > 0
    return HullEvidence(n, tuple(np.flatnonzero(counts == 0).tolist()),
                        tuple(np.flatnonzero(counts > full_fraction * np.prod(shape)).tolist()),
                        tuple(np.flatnonzero(touching).tolist()))


def frames_without_evidence(hulls: HullSet, features: np.ndarray) -> np.ndarray:
    """(K,) frames with nothing to track: an empty hull, or a feature row that is all zero or
    not finite (a subject outside every view gives zero features)."""
    features = np.asarray(features, dtype=np.float64).reshape(len(features), -1)
    blank = ~np.isfinite(features).all(axis=1) | ~np.any(features != 0, axis=1)
    empty = np.array([len(b) == 0 for b in hulls.body], dtype=bool)
    if len(empty) == len(blank):
        blank |= empty
    return np.flatnonzero(blank)


# --------------------------------------------------------------------------- features
@dataclass
class FeatureFrame:
    """One frame's features: ``values`` (1152,) for volume; ``contexts`` (200, 60) and
    ``contour`` (200, 2) for shape contexts."""

    index: int
    values: np.ndarray | None = None
    contexts: np.ndarray | None = None
    contour: np.ndarray | None = None


def hull_scale(hulls: HullSet, volume_norm: str = DEFAULT_VOLUME_NORM) -> tuple[float, float, float]:
    """The subject's (height, radius, count) from all of a capture's hulls (issue 11 §2), by
    the ``subject_scale`` rule of ``volume_norm`` ("stature" or "subject")."""
    return subject_scale(((hulls.surface_points(i), hulls.body_points(i))
                          for i in range(len(hulls))), rule=SCALE_RULES[volume_norm])


def volume_frames(hulls: HullSet, volume_norm: str = DEFAULT_VOLUME_NORM,
                  scale: Sequence[float] | None = None) -> Iterator[FeatureFrame]:
    """The raw volume descriptor of each hull (Sec. 5.1), from its surface and body voxels;
    ``volume_norm`` "stature" or "subject": in units of the capture's own subject, ``scale``
    when given (computed once by the caller), else ``hull_scale``."""
    if scale is None and volume_norm in SCALE_RULES:
        scale = hull_scale(hulls, volume_norm)
    kw = norm_kwargs(volume_norm, scale)
    for i in range(len(hulls)):
        yield FeatureFrame(i, values=volume_descriptor(hulls.surface_points(i),
                                                       hulls.body_points(i), **kw))


def shape_context_frames(masks: Iterable[tuple[int, np.ndarray]]) -> Iterator[FeatureFrame]:
    """Contour points and shape contexts (Sec. 5.1) of each (index, silhouette) of one view."""
    for i, mask in masks:
        with warnings.catch_warnings():
            # an empty silhouette gives all-zero points (EmptySilhouetteWarning); a warning
            # per such frame would drown the run's output
            warnings.simplefilter("ignore")
            p = contour_points(mask)
        yield FeatureFrame(i, contexts=shape_contexts(p), contour=p)


def collect_features(kind: str, frames: Iterable[FeatureFrame],
                     camera: str | None = None) -> FeatureSet:
    """The FeatureSet of a stream of FeatureFrames of one ``kind``."""
    frames = list(frames)
    if kind == "volume":
        return FeatureSet("volume", values=np.stack([f.values for f in frames]))
    return FeatureSet(kind, contexts=np.stack([f.contexts for f in frames]),
                      contours=np.stack([f.contour for f in frames]), camera=camera)


def replay_features(fs: FeatureSet) -> Iterator[FeatureFrame]:
    """The FeatureFrames of a collected FeatureSet."""
    n = len(fs.values) if fs.values is not None else len(fs.contexts)
    for i in range(n):
        if fs.values is not None:
            yield FeatureFrame(i, values=fs.values[i])
        else:
            yield FeatureFrame(i, contexts=fs.contexts[i], contour=fs.contours[i])
