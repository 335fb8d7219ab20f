"""The synthetic studio's camera rig: the paper's ring, or a ring fitted to the motion.

The standard ring (``recon.camera.ring_rig``: 8 cameras, radius 4 m around (0, 0, 0.9), 50
degrees horizontal field of view) covers a subject on a treadmill at the origin. A clip
synthesized with ``placement="world"`` moves as it was recorded, and can leave that ring's
views: CMU 09_12 walks 4.4 m along x, and seven of the eight cameras lose a joint out of
their images on 8-115 of its first 200 frames. A camera that does not see a voxel does not
vote on it (recon/hull.py), so there the hull is carved by fewer views, grows towards the
cameras that miss the body and touches the carving volume's boundary. That is a studio too small for its motion, not a tracking problem: a real studio
designs its rig around its capture area. ``fit_ring_rig`` does the same for the synthetic
studio: it centres the ring on the area the body covers and widens it until every camera sees
the body on every frame, with a margin.

One clip's captures at the two placements must be compared through the same cameras (the same
views and image resolution of the subject), so ``tools.studio.synth.studio_rig(..., "fit")``
fits the ring to the clip at both placements at once: the rig is a property of the clip, not
of its placement.
"""

from __future__ import annotations

import logging

import numpy as np

from hulltrack.motion.skeleton import Motion
from hulltrack.recon.camera import Camera, ring_rig

__all__ = ["BODY_PAD", "RIGS", "STANDARD_RADIUS", "VIEW_MARGIN", "body_corners",
           "fit_ring_rig", "view_margin"]

# ``synth --rig``: "ring" the paper's studio, "fit" a ring fitted to the clip (synth.studio_rig)
RIGS = ("ring", "fit")
# ring_rig's radius, the paper's studio: a fitted ring is never closer to the subject than it
# (a small motion keeps the standard ring's image scale)
STANDARD_RADIUS = 4.0
# from the joint centres to the body's surface: the head joint sits ~0.2 m below the crown,
# the hands and feet joints ~0.1-0.2 m inside the fingertips and toes, the torso ~0.15 m
# inside the skin (tools/studio/body.py); a box this much larger than the joints' holds the body
BODY_PAD = 0.3
# share of the image width / height kept free between the body's box and the image border
VIEW_MARGIN = 0.05
# the fitted radius is searched on this grid (metres), up to the largest radius
_RADIUS_STEP = 0.05
_MAX_RADIUS = 50.0

log = logging.getLogger(__name__)


def body_corners(motion: Motion, pad: float = BODY_PAD) -> np.ndarray:
    """The corners of a box around the body on every frame.

    Parameters
    ----------
    motion : a placed Motion (world coordinates)
    pad : metres added to the joints' box on every side (``BODY_PAD``); the box's bottom is
        clipped to the floor (z = 0), which the cameras need not see below

    Returns
    -------
    (T, 8, 3) corners of frame t's box (the joints' axis-aligned box grown by ``pad``).
    """
    pos = motion.positions()
    lo, hi = pos.min(axis=1) - pad, pos.max(axis=1) + pad
    lo[:, 2] = np.maximum(lo[:, 2], 0.0)
    pick = np.array(list(np.ndindex(2, 2, 2)), dtype=bool)  # (8, 3): take hi where True
    return np.where(pick[None], hi[:, None], lo[:, None])


def view_margin(cameras: list[Camera], points: np.ndarray) -> np.ndarray:
    """How far inside each camera's image each point projects.

    Parameters
    ----------
    cameras : the rig
    points : (..., 3) world points

    Returns
    -------
    (n_cameras, ...) the distance of the point's pixel from the nearest image border, as a
    share of the image's width (left and right borders) or height (top and bottom); the image
    spans [-0.5, W - 0.5] x [-0.5, H - 0.5] (pixel centres at integers). Negative: outside the
    image; -1 for a point behind the camera.
    """
    P = np.asarray(points, dtype=np.float64)
    shape = P.shape[:-1]
    out = np.empty((len(cameras),) + shape)
    for i, cam in enumerate(cameras):  # a handful of cameras; the points are vectorized
        u, v, z = cam.project_xyz(P[..., 0], P[..., 1], P[..., 2])
        mu = np.minimum(u + 0.5, cam.width - 0.5 - u) / cam.width
        mv = np.minimum(v + 0.5, cam.height - 0.5 - v) / cam.height
        out[i] = np.where(z > 0, np.minimum(mu, mv), -1.0)
    return out


def fit_ring_rig(
    points: np.ndarray,
    n: int = 8,
    size: tuple[int, int] = (1024, 768),
    hfov_deg: float = 50.0,
    height: float = 2.0,
    margin: float = VIEW_MARGIN,
    min_radius: float = STANDARD_RADIUS,
) -> list[Camera]:
    """The smallest ring (``ring_rig``) around the points that sees all of them, with a margin.

    The ring is centred on the middle of the points' horizontal bounding box (its target at
    the standard 0.9 m above the floor); its radius is the smallest on a 5 cm grid from
    ``min_radius`` at which every point projects into every camera's image at least
    ``margin`` inside its border (``view_margin``). Only the radius is fitted: the lens
    (``hfov_deg``), the cameras' height and the image size are the studio's.

    Parameters
    ----------
    points : (..., 3) world points every camera must see (e.g. ``body_corners``)
    n, size, hfov_deg, height : as ``ring_rig``
    margin : share of the image width / height kept free around the points
    min_radius : the smallest radius tried (the standard ring's by default)

    Returns
    -------
    The n cameras of the fitted ring (names cam0..cam{n-1}, cam0 at azimuth 0).

    Raises
    ------
    ValueError
        When no radius up to 50 m sees every point (a field of view too narrow for the
        margin, or points spread over tens of metres).
    """
    P = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(P) == 0 or not np.all(np.isfinite(P)):
        raise ValueError("fit_ring_rig needs finite points to cover")
    xy_lo, xy_hi = P[:, :2].min(axis=0), P[:, :2].max(axis=0)
    centre = (xy_lo + xy_hi) / 2
    target = (float(centre[0]), float(centre[1]), 0.9)
    for radius in np.arange(min_radius, _MAX_RADIUS + 1e-9, _RADIUS_STEP):
        # a Python loop over candidate radii (hundreds at most), the points vectorized; the
        # margin grows with the radius for points inside the ring, so the first one found is
        # the smallest on the grid
        cams = ring_rig(n, radius=float(round(radius, 6)), height=height, size=tuple(size),
                        hfov_deg=hfov_deg, target=target)
        if view_margin(cams, P).min() >= margin:
            log.info("ring fitted to the motion: radius %.2f m around (%.2f, %.2f)", radius,
                     *target[:2])
            return cams
    raise ValueError(f"no ring of radius {min_radius:g}-{_MAX_RADIUS:g} m with a {hfov_deg:g} "
                     f"degree field of view sees the {xy_hi[0] - xy_lo[0]:.1f} x "
                     f"{xy_hi[1] - xy_lo[1]:.1f} m motion with a {margin:g} margin")
