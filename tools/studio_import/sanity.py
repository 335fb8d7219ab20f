"""The sanity report of an import: what would make the hulls wrong, said before carving.

Each check gives ``{"check", "ok", "message"}``: cameras below the floor (a calibration whose
up axis is wrong puts them there, and a phantom hull appears under the floor), a volume
that not every camera sees (a voxel outside a view is carved away by it), a hull that
touches the volume's boundary (the volume cuts the subject; the floor face, where the feet
stand, does not count), and an empty hull on sample frames (wrong units, a wrong
background, or no subject).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hulltrack.recon.camera import Camera

__all__ = ["EMPTY_VOXELS", "SEEN", "check_cameras_above_floor", "check_hulls",
           "check_volume_seen"]

SEEN = 0.99  # a camera "sees the volume" when this fraction of its sample points is in view
EMPTY_VOXELS = 50  # a hull with fewer occupied voxels is empty


def check_cameras_above_floor(cameras: Sequence[Camera]) -> dict:
    """Every camera centre above the floor (z > 0)."""
    below = {c.name: round(float(c.center[2]), 3) for c in cameras if c.center[2] <= 0}
    if below:
        return {"check": "cameras above the floor", "ok": False,
                "message": f"camera(s) below the floor (z in m): {below}; is --up right?"}
    return {"check": "cameras above the floor", "ok": True,
            "message": "every camera is above the floor (z from "
                       f"{min(c.center[2] for c in cameras):.2f} m)"}


def check_volume_seen(fractions: dict[str, float]) -> dict:
    """Every camera sees the whole volume (``volume.seen_fraction``)."""
    short = {n: round(f, 3) for n, f in fractions.items() if f < SEEN}
    if short:
        return {"check": "volume seen by every camera", "ok": False,
                "message": f"not every camera sees the whole volume (fraction seen): {short}"}
    return {"check": "volume seen by every camera", "ok": True,
            "message": "every camera sees the whole volume"}


def check_hulls(occupancies: Sequence[np.ndarray], frames: Sequence[int]) -> list[dict]:
    """Empty hulls and hulls touching the volume's sides or top, on sample frames
    (bool (nx, ny, nz) occupancies of the frames ``frames``)."""
    empty = [f for f, occ in zip(frames, occupancies) if occ.sum() < EMPTY_VOXELS]
    touching = {}
    for f, occ in zip(frames, occupancies):
        faces = {"x min": occ[0], "x max": occ[-1], "y min": occ[:, 0], "y max": occ[:, -1],
                 "z max": occ[:, :, -1]}
        hit = [k for k, face in faces.items() if face.any()]
        if hit and f not in empty:
            touching[f] = hit
    out = [{"check": "hull not empty", "ok": not empty,
            "message": (f"empty hull (< {EMPTY_VOXELS} voxels) on sample frame(s) {empty}: "
                        "check the units, the backgrounds and the volume") if empty else
            f"the hull is not empty on the sample frames {list(frames)}"},
           {"check": "hull inside the volume", "ok": not touching,
            "message": (f"the hull touches the volume's boundary on sample frame(s) "
                        f"{touching}: enlarge --volume") if touching else
            "the hull stays inside the volume on the sample frames"}]
    return out
