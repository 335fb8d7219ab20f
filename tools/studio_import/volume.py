"""The carving volume of an imported recording (capture.json "volume").

A box around the subject: its horizontal centre is the silhouettes' triangulated centre
(each view's silhouette centroid is a ray; the point nearest all rays), or without
backgrounds the cameras' common centre (``frame.rig_centre``); its extent is the subject's
(``HALF_WIDTH`` either side, floor to ``HEIGHT``), cut down to the part of it every camera
sees. ``--volume`` overrides all of it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from hulltrack.recon.camera import Camera

__all__ = ["HALF_WIDTH", "HEIGHT", "parse_volume", "seen_fraction", "silhouette_centre",
           "subject_volume", "triangulate_rays"]

HALF_WIDTH = 1.1  # m, as the synthetic studio's DEFAULT_VOLUME
HEIGHT = 2.2


def parse_volume(text: str) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """``"xmin,ymin,zmin,xmax,ymax,zmax"`` (metres, world frame) -> (lo, hi)."""
    try:
        v = [float(x) for x in text.replace(" ", "").split(",")]
    except ValueError:
        v = []
    if len(v) != 6 or not all(np.isfinite(v)) or not all(a < b for a, b in zip(v[:3], v[3:])):
        raise ValueError(f"--volume takes xmin,ymin,zmin,xmax,ymax,zmax in metres with each "
                         f"min < max, got {text!r}")
    return tuple(v[:3]), tuple(v[3:])


def triangulate_rays(origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(3,) the least-squares point nearest to rays (origins (N, 3), unit directions (N, 3))."""
    P = np.eye(3)[None] - directions[:, :, None] * directions[:, None, :]
    return np.linalg.solve(P.sum(0), np.einsum("nij,nj->i", P, origins))


def silhouette_centre(cameras: Sequence[Camera],
                      masks: Sequence[Mapping[str, np.ndarray]]) -> np.ndarray | None:
    """(3,) the triangulated centre of the silhouettes over sample frames (their centroids'
    rays), None when fewer than two views have a silhouette."""
    origins, dirs = [], []
    for frame in masks:
        for c in cameras:
            m = frame.get(c.name)
            if m is None or m.sum() < 0.001 * m.size:
                continue
            v, u = np.nonzero(m)
            origins.append(c.center)
            dirs.append(c.pixel_rays(np.array([[u.mean(), v.mean()]]))[0])
    if len(origins) < 2:
        return None
    return triangulate_rays(np.array(origins), np.array(dirs))


def seen_fraction(cameras: Sequence[Camera], lo, hi, step: float = 0.1) -> dict[str, float]:
    """Per camera, the fraction of the box's sample points (``step`` apart) in its image and
    in front of it."""
    axes = [np.arange(a + step / 2, b, step) if b - a > step else np.array([(a + b) / 2])
            for a, b in zip(lo, hi)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    return {c.name: float(_in_view(c, pts).mean()) for c in cameras}


def _in_view(c: Camera, pts: np.ndarray) -> np.ndarray:
    uv, z = c.project(pts)
    return (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= c.width - 1) & (uv[:, 1] >= 0) & \
        (uv[:, 1] <= c.height - 1)


def subject_volume(cameras: Sequence[Camera], centre: np.ndarray,
                   step: float = 0.05) -> tuple[tuple, tuple]:
    """The box of the subject around ``centre`` (x, y), floor to ``HEIGHT``, cut to the
    bounding box of its points that every camera sees (the whole box when none is)."""
    lo = np.array([centre[0] - HALF_WIDTH, centre[1] - HALF_WIDTH, 0.0])
    hi = np.array([centre[0] + HALF_WIDTH, centre[1] + HALF_WIDTH, HEIGHT])
    axes = [np.arange(a + step / 2, b, step) for a, b in zip(lo, hi)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    seen = np.logical_and.reduce([_in_view(c, pts) for c in cameras])
    if seen.any():
        lo = np.maximum(lo, pts[seen].min(0) - step / 2)
        hi = np.minimum(hi, pts[seen].max(0) + step / 2)
    return tuple(float(x) for x in lo.round(3)), tuple(float(x) for x in hi.round(3))
