"""Shape contexts of a silhouette's outer contour (paper Sec. 5.1; Belongie et al. 2002).

From one chosen camera's silhouette: its outer contour (OpenCV ``findContours``), N_s = 200
points evenly spaced along it by arc length; for each point a log-polar histogram of the other
points with N_o = 12 orientation x N_r = 5 radius bins, radii normalized by the mean pairwise
distance of the points (the silhouette's size, so the feature does not depend on the subject's
distance from the camera). The bag of features over a codebook is in ``descriptors/codebook.py``.

Decisions
---------
- Contour: the largest-area external contour (holes and stray blobs are ignored), traced
  with every boundary pixel (``CHAIN_APPROX_NONE``) in pixel-centre coordinates, closed;
  the n points start at OpenCV's first contour point (its top-most, then left-most pixel), so
  that a translated mask gives the translated points exactly.
- Radial bins: Belongie's log-spaced edges from 1/8 to 2 times the mean pairwise distance,
  ``np.geomspace(1/8, 2, 6)`` = 0.125, 0.218, 0.379, 0.660, 1.149, 2.0; points nearer than
  1/8 or at / beyond 2 are not counted. Orientation: angle of (p_j - p_i) in image coordinates
  (x right, y down), ``atan2(dy, dx)`` mod 2 pi, bin k covering [k, k+1) * 30 degrees.
- Histogram: raw counts (each row sums to at most n - 1), laid out as
  ``(n_radius, n_orient)`` ravelled (radius-major): column ``r * n_orient + o``.
- Empty silhouette (no foreground, or a contour of zero length): ``contour_points`` returns
  n copies of (0, 0) and an ``EmptySilhouetteWarning``; points that all coincide have no size,
  so ``shape_contexts`` returns all-zero histograms, which ``Codebook.feature`` does not vote:
  the bag-of-features is all zeros. Shapes stay fixed ((n, 2), (n, 60)) for batched callers.
"""

from __future__ import annotations

import warnings

import cv2
import numpy as np

N_POINTS = 200
N_ORIENT = 12
N_RADIUS = 5
R_INNER = 1.0 / 8.0
R_OUTER = 2.0


class EmptySilhouetteWarning(UserWarning):
    """A silhouette has no usable contour; its shape feature is all zeros."""


def radial_edges(n_radius: int = N_RADIUS, r_inner: float = R_INNER,
                 r_outer: float = R_OUTER) -> np.ndarray:
    """(n_radius + 1,) log-spaced radial bin edges, in units of the mean pairwise distance."""
    return np.geomspace(r_inner, r_outer, n_radius + 1)


def resample_closed(curve: np.ndarray, n: int) -> np.ndarray:
    """n points evenly spaced by arc length along the closed polyline ``curve`` (M, 2),
    starting at its first vertex."""
    c = np.asarray(curve, dtype=np.float64)
    closed = np.vstack([c, c[:1]])
    seg = np.linalg.norm(np.diff(closed, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    total = s[-1]
    if total <= 0:
        return np.repeat(c[:1], n, axis=0)
    t = np.arange(n) * (total / n)
    return np.column_stack([np.interp(t, s, closed[:, 0]), np.interp(t, s, closed[:, 1])])


def contour_points(mask: np.ndarray, n: int = N_POINTS, frame: int | str | None = None) -> np.ndarray:
    """(n, 2) points evenly spaced by arc length along the silhouette's outer contour.

    Parameters
    ----------
    mask : (H, W) bool or 0/1 silhouette.
    n : number of points (N_s = 200 in the paper).
    frame : optional frame / camera id, only for the warning message.

    Returns
    -------
    (n, 2) float64 pixel coordinates (x, y); all zeros with an ``EmptySilhouetteWarning``
    when there is no contour of positive length.
    """
    m = np.asarray(mask)
    if m.ndim != 2:
        raise ValueError(f"contour_points: mask must be 2-D, got shape {m.shape}")
    if n < 2:
        raise ValueError(f"contour_points: need n >= 2 points, got {n}")
    img = (m != 0).astype(np.uint8)
    contours, _ = cv2.findContours(img, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if contours:
        best = max(contours, key=lambda c: (cv2.contourArea(c), len(c)))
        curve = best.reshape(-1, 2).astype(np.float64)
        if len(curve) >= 2:
            return resample_closed(curve, n)
    where = "" if frame is None else f" ({frame})"
    warnings.warn(f"contour_points: empty silhouette{where}; shape feature set to zeros",
                  EmptySilhouetteWarning, stacklevel=2)
    return np.zeros((n, 2))


def shape_contexts(
    points: np.ndarray,
    n_orient: int = N_ORIENT,
    n_radius: int = N_RADIUS,
    r_inner: float = R_INNER,
    r_outer: float = R_OUTER,
) -> np.ndarray:
    """Log-polar histograms of the other points around each point (Sec. 5.1).

    Parameters
    ----------
    points : (n, 2) edge points (pixels).
    n_orient, n_radius : orientation and radius bins (12 and 5 in the paper).
    r_inner, r_outer : radial range in units of the mean pairwise distance (Belongie's 1/8, 2).

    Returns
    -------
    (n, n_radius * n_orient) float64 counts, column ``r * n_orient + o``; all zeros when the
    points have no extent (empty silhouette).
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"shape_contexts: points must be (n, 2), got {p.shape}")
    n = len(p)
    n_bins = n_orient * n_radius
    if n < 2:
        return np.zeros((n, n_bins))
    d = p[None, :, :] - p[:, None, :]  # d[i, j] = p_j - p_i
    r = np.hypot(d[..., 0], d[..., 1])
    off = ~np.eye(n, dtype=bool)
    mean_r = r[off].mean()
    if not mean_r > 0:
        return np.zeros((n, n_bins))
    edges = radial_edges(n_radius, r_inner, r_outer)
    rb = np.searchsorted(edges, r / mean_r, side="right") - 1  # bin k: edges[k] <= r < edges[k+1]
    theta = np.mod(np.arctan2(d[..., 1], d[..., 0]), 2 * np.pi)
    ob = np.minimum((theta * (n_orient / (2 * np.pi))).astype(np.intp), n_orient - 1)
    keep = off & (rb >= 0) & (rb < n_radius)
    rows = np.broadcast_to(np.arange(n)[:, None], (n, n))
    idx = rows[keep] * n_bins + rb[keep] * n_orient + ob[keep]
    return np.bincount(idx, minlength=n * n_bins).reshape(n, n_bins).astype(np.float64)


def shape_context_feature(mask: np.ndarray, codebook, n: int = N_POINTS,
                          frame: int | str | None = None) -> np.ndarray:
    """(k,) bag-of-features of one silhouette: contour -> shape contexts -> codebook votes."""
    pts = contour_points(mask, n, frame=frame)
    return codebook.feature(shape_contexts(pts, codebook.n_orient, codebook.n_radius,
                                           codebook.r_inner, codebook.r_outer))


# INTERFACES.md names the codebook beside the contexts
from hulltrack.descriptors.codebook import Codebook, CodebookSizeError  # noqa: F401
