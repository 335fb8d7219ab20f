"""The cylindrical volume descriptor of a visual hull (paper Sec. 5.1, Fig. 9).

A vertical centre line passes through the median (x, y) of all the body's voxels; around it a
cylinder is cut into ``n_height`` height divisions x ``n_azimuth`` azimuth divisions (16 x 36
in the paper). Each bin holds the number of *surface* voxels falling in it and their mean
distance from the centre line: 16 * 36 * 2 = 1152 values.

Decisions (NOTES.md "Features (Sec. 5.1)" leaves them open)
------------------------------------------------------------
- **Height range**: metric and anchored at the hull itself. Height is measured from the
  lowest body voxel (``z - min z``), and the bins split ``height_range = (0.0, 2.2)`` metres of
  that height evenly (13.75 cm per division). Anchoring at the hull's own lowest point makes the
  descriptor exactly invariant to translation in x, y *and* z (a jog's flight phase does not
  shift every bin), while fixed metric bins keep the same body part in the same bin across
  frames of different poses (normalizing by the hull's own height would move every bin when an
  arm is raised). 2.2 m covers a tall subject with raised arms; surface voxels outside the range
  are clipped into the bottom / top division so that the counts always sum to the number of
  surface voxels. ``height_range=None`` instead splits the hull's own [min z, max z] extent
  (scale-normalized in height, for subjects of very different sizes).
- **Azimuth**: angle of (x - cx, y - cy) about +z, counter-clockwise from +x, in [0, 2 pi);
  division k covers [k, k+1) * 360 / n_azimuth degrees. A voxel on the centre line itself
  (distance 0) goes to division 0.
- **Empty bin**: count 0 and mean distance 0 (never NaN); the count tells the two apart.
- **Layout**: ``[counts (n_height, n_azimuth) ravelled, mean distances (n_height,
  n_azimuth) ravelled]``, height division 0 the lowest, row-major (height-major), so
  ``f[:576].reshape(16, 36)`` is the count image and ``f[576:].reshape(16, 36)`` the distance
  image. Counts are raw voxel numbers (they scale with the voxel size; the
  ``FeatureNormalizer`` fitted on training features of the same voxel size absorbs that);
  distances are metres.
- **Exact translation invariance**: coordinates relative to the centre line and the lowest
  voxel are rounded to 1 nm before binning, so float rounding of a translated copy cannot move
  a voxel that sits exactly on a bin boundary (voxel lattices put many there); a voxel on an
  edge belongs to the upper / counter-clockwise bin.
- **Empty hull**: the all-zero feature and a ``EmptyHullWarning``. With surface voxels but no
  body voxels, the surface voxels stand in for the body.
- **Subject normalization** (issue 11 §2, option ``scale``; None = the paper's metric
  descriptor; the pipeline's default is "stature", ``VOLUME_NORMS``). A new subject differs
  in height and girth, which moves body parts across the metric height bins and shifts every
  distance and count. With ``scale = (H, R, N)`` from ``subject_scale`` (one figure per
  capture, from its own hulls: robust to the pose of any one frame, unlike a per-frame hull
  height, which moves every bin when an arm is raised), heights are in units of H (bins over
  ``SUBJECT_HEIGHT_RANGE``), distances in units of R and counts in units of N.
  ``VOLUME_NORMS`` names the variants: "stature" (H from the top of the head, so that one
  subject gets one scale whatever the capture's motion), "subject" (H from the hull's
  extent) and "metric".
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable, Sequence

import numpy as np

N_HEIGHT = 16
N_AZIMUTH = 36
HEIGHT_RANGE = (0.0, 2.2)
VOLUME_DIM = 2 * N_HEIGHT * N_AZIMUTH
VOLUME_NORMS = ("stature", "subject", "metric")
"""The descriptor's units (issue 11 §2): "stature" (the default: the subject's scale by
``subject_scale(rule="stature")``), "subject" (the scale by ``rule="extent"``, the release of
2026-12-22) or "metric" (the paper's)."""
DEFAULT_VOLUME_NORM = VOLUME_NORMS[0]
SCALE_RULES = {"stature": "stature", "subject": "extent"}
"""The ``subject_scale`` rule of each subject-normalized entry of ``VOLUME_NORMS``."""
COLUMN_RADIUS = 0.08
"""Metres about the centre line within which the top of the hull is the top of the head."""
# in units of the subject's height H: 1.3 H covers raised arms (2.2 m for a 1.7 m subject)
SUBJECT_HEIGHT_RANGE = (0.0, 1.3)
_SNAP = 9  # decimals (metres) the centre- and floor-relative coordinates are rounded to
# in bin units: a voxel exactly on a bin edge (voxel layers often are: 2.2 m / 16 = 8 voxels
# of 2.2 m / 128) goes to the upper bin whatever the rounding of the division
_EDGE = 1e-7


class EmptyHullWarning(UserWarning):
    """A frame's hull has no voxels; its descriptor is all zeros."""


def _as_points(a: np.ndarray, what: str) -> np.ndarray:
    pts = np.asarray(a, dtype=np.float64)
    if pts.size == 0:
        return pts.reshape(0, 3)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"volume_descriptor: {what} must be (N, 3), got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"volume_descriptor: {what} contains non-finite coordinates")
    return pts


def centre_line(body_pts: np.ndarray) -> np.ndarray:
    """(2,) x, y of the vertical centre line: the median of all body voxels (Sec. 5.1)."""
    body = _as_points(body_pts, "body_pts")
    if len(body) == 0:
        raise ValueError("centre_line: no body voxels")
    return np.median(body[:, :2], axis=0)


def subject_scale(frames: Iterable[tuple[np.ndarray, np.ndarray]], rule: str = "stature",
                  column_radius: float = COLUMN_RADIUS) -> tuple[float, float, float]:
    """(H, R, N) of one subject's capture, for ``volume_descriptor(scale=...)``.

    ``frames``: (surface_pts, body_pts) pairs; empty frames are skipped. N is the median
    number of surface voxels per frame. H and R by ``rule``:

    - "stature" (the default): H is the 90th percentile over frames of the top of the
      *head*, the highest body voxel within ``column_radius`` of the centre line, above the
      lowest body voxel. One subject then gets one H whatever it does: a raised arm or hand
      (beside the head) lifts the hull's top but not the head's. Measured on the training
      captures of the experiment's sets (one skeleton each): the four Bandai actions of
      take 001 get H 1.455 m on all four (by the hull's extent: 1.575-1.770 m), the six
      13_31 segments 1.725-1.815 m (1.741-1.815 m).
    - "extent": H is the 90th percentile over frames of the body hull's height (max z -
      min z), the release of 2026-12-22: a capture whose subject raises an arm on most
      frames gets a taller H than another capture of the same subject, and every height
      bin moves.

    R, by either rule, is the median over frames of the median horizontal distance of the
    surface voxels from the centre line. (Its 10th percentile would be steadier across one
    subject's captures, 0.138-0.175 m against 0.142-0.228 m on the 13_31 segments, but it
    did worse on the cross-subject training checks: docs/results/decisions.md.) A capture with no body voxel near the centre line on any frame falls back to the
    hull's extent for H.
    """
    if rule not in ("stature", "extent"):
        raise ValueError(f"unknown subject scale rule {rule!r}; one of ('stature', 'extent')")
    hs, heads, rs, ns = [], [], [], []
    for surf, body in frames:
        surf = _as_points(surf, "surface_pts")
        body = surf if body is None or len(body) == 0 else _as_points(body, "body_pts")
        if len(surf) == 0:
            continue
        c = np.median(body[:, :2], axis=0)
        z0 = float(body[:, 2].min())
        hs.append(float(body[:, 2].max()) - z0)
        near = np.hypot(*(body[:, :2] - c).T) < column_radius
        if near.any():
            heads.append(float(body[near, 2].max()) - z0)
        rs.append(float(np.median(np.hypot(*(surf[:, :2] - c).T))))
        ns.append(float(len(surf)))
    if not hs:
        raise ValueError("subject_scale: every frame's hull is empty")
    h = hs if rule == "extent" or not heads else heads
    return (float(np.percentile(h, 90)), float(np.median(rs)), float(np.median(ns)))


def norm_kwargs(volume_norm: str, scale: tuple[float, float, float] | None) -> dict:
    """``volume_descriptor`` keyword arguments of one of ``VOLUME_NORMS`` ("metric": none;
    "stature" or "subject": the subject's ``scale`` and the height range in units of its
    height)."""
    if volume_norm not in VOLUME_NORMS:
        raise ValueError(f"unknown volume normalization {volume_norm!r}; one of {VOLUME_NORMS}")
    if volume_norm == "metric":
        return {}
    if scale is None:
        raise ValueError("the subject-normalized volume descriptor needs the subject's scale")
    return {"scale": tuple(float(v) for v in scale), "height_range": SUBJECT_HEIGHT_RANGE}


def volume_descriptor(
    surface_pts: np.ndarray,
    body_pts: np.ndarray | None = None,
    n_height: int = N_HEIGHT,
    n_azimuth: int = N_AZIMUTH,
    height_range: tuple[float, float] | None = HEIGHT_RANGE,
    frame: int | str | None = None,
    floor: float | None = None,
    scale: tuple[float, float, float] | None = None,
) -> np.ndarray:
    """Cylindrical volume descriptor of one hull (Sec. 5.1): 16 x 36 x [count, mean distance].

    Parameters
    ----------
    surface_pts : (N, 3) world centres of the hull's surface voxels (metres, z up).
    body_pts : (M, 3) world centres of all the hull's voxels; the centre line passes through
        their median (x, y), and their lowest z anchors the height bins. ``None`` or empty:
        the surface voxels stand in.
    n_height, n_azimuth : number of height and azimuth divisions (16 and 36 in the paper).
    height_range : (lo, hi) metres above the lowest body voxel split into ``n_height`` even
        divisions (voxels outside are clipped into the end divisions); ``None``: the hull's
        own [min z, max z] extent. See the module docstring for why.
    frame : optional frame id, only for the warning message.
    floor : optional z of the floor: heights are then measured from it instead of from the
        lowest body voxel (invariance to horizontal translations only; a jog's flight phase
        then shows in the feature).
    scale : optional (H, R, N) of the subject (``subject_scale``): heights in units of H (and
        ``height_range`` too; pass ``SUBJECT_HEIGHT_RANGE``), distances in units of R, counts
        in units of N (module docstring). None: metric (the paper's descriptor).

    Returns
    -------
    (2 * n_height * n_azimuth,) float64: counts then mean distances, each (n_height, n_azimuth)
    ravelled, height division 0 lowest. All zeros (and an ``EmptyHullWarning``) for an empty
    hull.
    """
    n_bins = n_height * n_azimuth
    surf = _as_points(surface_pts, "surface_pts")
    body = surf if body_pts is None else _as_points(body_pts, "body_pts")
    if len(body) == 0:
        body = surf
    out = np.zeros(2 * n_bins)
    if len(surf) == 0:
        where = "" if frame is None else f" (frame {frame})"
        warnings.warn(f"volume_descriptor: empty hull{where}; feature set to zeros",
                      EmptyHullWarning, stacklevel=2)
        return out

    cx, cy = np.median(body[:, 0]), np.median(body[:, 1])
    # offsets snapped to 1 nm: the rounding of a translated copy (x + t) - (cx + t) then never
    # moves a voxel lying on a bin boundary (an axis, a height edge) into the next bin
    dx = np.round(surf[:, 0] - cx, _SNAP)
    dy = np.round(surf[:, 1] - cy, _SNAP)
    dist = np.hypot(dx, dy)
    # azimuth in [0, 2 pi); mod keeps -0.0 / tiny negatives from wrapping to bin n_azimuth
    az = np.mod(np.arctan2(dy, dx), 2 * np.pi)
    ia = np.minimum((az * (n_azimuth / (2 * np.pi)) + _EDGE).astype(np.intp), n_azimuth - 1)

    zmin = body[:, 2].min() if floor is None else float(floor)
    if height_range is None:
        lo, span = 0.0, max(round(float(body[:, 2].max() - zmin), _SNAP), 1e-9)
        if scale is not None:
            span /= float(scale[0])
    else:
        lo, hi = float(height_range[0]), float(height_range[1])
        if not hi > lo:
            raise ValueError(f"volume_descriptor: height_range {height_range} is empty")
        span = hi - lo
    hu = 1.0 if scale is None else float(scale[0])
    h = (np.round(surf[:, 2] - zmin, _SNAP) / hu - lo) * (n_height / span)
    ih = np.clip(np.floor(h + _EDGE), 0, n_height - 1).astype(np.intp)

    idx = ih * n_azimuth + ia
    counts = np.bincount(idx, minlength=n_bins).astype(np.float64)
    sums = np.bincount(idx, weights=dist, minlength=n_bins)
    out[:n_bins] = counts
    np.divide(sums, counts, out=out[n_bins:], where=counts > 0)
    if scale is not None:
        out[:n_bins] /= float(scale[2])
        out[n_bins:] /= float(scale[1])
    return out


def volume_descriptors(
    frames: Iterable[tuple[np.ndarray, np.ndarray | None]] | Sequence[np.ndarray],
    **kwargs,
) -> np.ndarray:
    """(T, 1152) descriptors of many frames.

    Parameters
    ----------
    frames : iterable of ``(surface_pts, body_pts)`` pairs (or of bare surface arrays).
    **kwargs : passed to ``volume_descriptor``.
    """
    rows = []
    for t, fr in enumerate(frames):
        if isinstance(fr, tuple):
            surf, body = fr
        else:
            surf, body = fr, None
        rows.append(volume_descriptor(surf, body, frame=t, **kwargs))
    n_bins = kwargs.get("n_height", N_HEIGHT) * kwargs.get("n_azimuth", N_AZIMUTH)
    return np.vstack(rows) if rows else np.zeros((0, 2 * n_bins))


def descriptor_images(
    feature: np.ndarray, n_height: int = N_HEIGHT, n_azimuth: int = N_AZIMUTH
) -> tuple[np.ndarray, np.ndarray]:
    """Split a descriptor into its (n_height, n_azimuth) count and distance images."""
    f = np.asarray(feature, dtype=np.float64)
    n_bins = n_height * n_azimuth
    if f.shape[-1] != 2 * n_bins:
        raise ValueError(f"descriptor_images: expected {2 * n_bins} values, got {f.shape[-1]}")
    lead = f.shape[:-1]
    return (f[..., :n_bins].reshape(*lead, n_height, n_azimuth),
            f[..., n_bins:].reshape(*lead, n_height, n_azimuth))


def azimuth_shifts(feature: np.ndarray, shifts: np.ndarray | Sequence[int],
                   n_height: int = N_HEIGHT, n_azimuth: int = N_AZIMUTH) -> np.ndarray:
    """(S, F) the descriptor of the hull turned about its centre line by ``s`` azimuth
    divisions (s * 360 / n_azimuth degrees counter-clockwise) for every s of ``shifts``.

    The centre line passes through the body's median (x, y) and the bins are measured
    counter-clockwise from +x, so turning the subject by a whole number of divisions is an
    exact cyclic shift of both images along their azimuth axis: division k moves to k + s
    (issue 12 §3, the tracked heading).
    """
    counts, dists = descriptor_images(feature, n_height, n_azimuth)
    s = np.asarray(shifts, dtype=np.int64).reshape(-1)
    src = (np.arange(n_azimuth)[None, :] - s[:, None]) % n_azimuth  # (S, n_azimuth)
    c = counts[:, src].transpose(1, 0, 2)  # (S, n_height, n_azimuth)
    d = dists[:, src].transpose(1, 0, 2)
    return np.concatenate([c.reshape(len(s), -1), d.reshape(len(s), -1)], axis=1)


# INTERFACES.md names the normalizer beside the descriptor
from hulltrack.descriptors.normalize import VOLUME_GROUPS, FeatureNormalizer  # noqa: F401
