"""The calibration's units and up axis, and the rig moved into the project's world frame.

The project's world is metres, z up, floor at z = 0 (motion/skeleton.py). A studio
calibration is in the units of its checkerboard (often mm) and in the board's frame, which
may point z down (the UU recording) or be y up (many OpenCV and EasyMocap setups). Its
floor is taken to be the board's plane z = 0 (y = 0 for a y-up board).

- Units: the cameras' median distance to the point nearest all their optical axes (the
  studio's centre) must be a plausible studio distance, ``PLAUSIBLE_M`` metres; the units
  detected are those that put it nearest ``TYPICAL_M``.
- Up: each camera's up vector in the world is ``-R^T (0, 1, 0)`` (OpenCV's image y points
  down); their mean points up in a studio whose cameras are level or look down at the
  subject, and the detected axis is the nearest of +z, -z, +y, -y.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hulltrack.recon.camera import Camera

__all__ = ["PLAUSIBLE_M", "UNITS", "UPS", "detect_units", "detect_up", "rig_centre",
           "studio_distance", "to_world", "up_rotation"]

UNITS = {"mm": 1e-3, "cm": 1e-2, "m": 1.0}
PLAUSIBLE_M = (0.3, 30.0)
TYPICAL_M = 3.0
# rotations A taking the calibration's axes to the project's (x_world = A x_calibration):
# each maps its up axis to +z and is a proper rotation
UPS = {
    "+z": np.eye(3),
    "-z": np.diag([1.0, -1.0, -1.0]),
    "+y": np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),
    "-y": np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]),
}


def rig_centre(cameras: Sequence[Camera]) -> np.ndarray:
    """(3,) the point nearest (least squares) to every camera's optical axis: where the
    cameras look together, the centre of their common field of view."""
    A = np.zeros((3, 3))
    b = np.zeros(3)
    for c in cameras:
        d = c.R[2]  # the optical axis in world coordinates (third row of R)
        P = np.eye(3) - np.outer(d, d)
        A += P
        b += P @ c.center
    if len(cameras) < 2 or np.linalg.cond(A) > 1e8:  # one camera or parallel axes
        return np.mean([c.center + c.R[2] for c in cameras], axis=0)
    return np.linalg.solve(A, b)


def studio_distance(cameras: Sequence[Camera]) -> float:
    """The cameras' median distance to ``rig_centre``, in the calibration's units."""
    centre = rig_centre(cameras)
    return float(np.median([np.linalg.norm(c.center - centre) for c in cameras]))


def detect_units(cameras: Sequence[Camera]) -> tuple[str, float]:
    """(units, studio distance in those units' metres): the units of ``UNITS`` whose studio
    distance is plausible and nearest ``TYPICAL_M`` ("m" when none is plausible)."""
    d = studio_distance(cameras)
    lo, hi = PLAUSIBLE_M
    fits = {u: d * s for u, s in UNITS.items() if lo <= d * s <= hi}
    if not fits:
        return "m", d
    best = min(fits, key=lambda u: abs(np.log(fits[u] / TYPICAL_M)))
    return best, fits[best]


def detect_up(cameras: Sequence[Camera]) -> str:
    """The calibration's up axis (one of ``UPS``): the nearest to the cameras' mean up."""
    mean_up = np.mean([-c.R[1] for c in cameras], axis=0)  # -R^T (0, 1, 0) is minus R's row 1
    return max(UPS, key=lambda k: float(UPS[k].T[:, 2] @ mean_up))


def up_rotation(up: str) -> np.ndarray:
    """The rotation taking a calibration whose up axis is ``up`` to z up."""
    if up not in UPS:
        raise ValueError(f"--up must be one of {list(UPS)}, got {up!r}")
    return UPS[up]


def to_world(cameras: Sequence[Camera], scale: float, up: str) -> list[Camera]:
    """The rig in the project's world: metres (``scale`` per calibration unit), z up.

    With ``x_world = A (scale x_calibration)``: ``x_cam = R x_cal + t`` becomes
    ``x_cam = (R A^T) x_world + scale t`` in metres.
    """
    A = up_rotation(up)
    return [Camera(c.name, c.K, c.dist, c.R @ A.T, c.t * scale, c.width, c.height)
            for c in cameras]
