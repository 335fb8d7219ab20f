"""The tracked motion in the world (issue 12 §4): the subject's skeleton, the root trajectory
and the heading that go with a track's root-relative, heading-free joint rotations.

- Skeleton: the capture's mocap skeleton when it has one; else a procedural body
  (motion/procedural.py ``body_skeleton``) of a given standing height, or of the hull's: the
  95th percentile over frames of the hull's top above the floor (a subject who never stands
  up, such as a seated one, gets too short a skeleton this way; give the height then).
- Root: x, y the centroid of the hull's occupied voxels (frames with an empty hull take the
  nearest frame's); z the height at which the pose's lowest joint clears the floor by the
  body's ankle height (motion/procedural.py ``BodyParams.ankle_ratio``).
- Heading: the tracked heading (``TrackerConfig(heading="track")``, tracker/heading.py:
  degrees relative to the training captures', which treadmill placement turns to face +x),
  in radians; zeros for a track whose heading was not tracked (the poses are heading-free).
Pure: arrays in, a ``WorldTrack`` out.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from hulltrack.motion.procedural import BodyParams, body_skeleton
from hulltrack.motion.skeleton import Motion, Skeleton, forward_kinematics
from hulltrack.tools.io.hulls import HullSet
from hulltrack.tools.io.track_file import WorldTrack
from hulltrack.tracker.result import TrackResult

__all__ = ["hull_height", "root_trajectory", "subject_skeleton", "world_track"]

_BODY = BodyParams()
# standing height (floor to the top of the head) per unit of Skeleton.height() (ankle to the
# head joint), and the ankle joint's clearance above the floor per unit of standing height
_STANDING_PER_SKELETON = _BODY.height / body_skeleton(_BODY).height()


def hull_height(hulls: HullSet, floor: float = 0.0, percentile: float = 95.0) -> float | None:
    """The subject's standing height from the hulls: the ``percentile`` over non-empty
    frames of the hull's top (the top voxel's upper face) above ``floor``; None when every
    hull is empty."""
    tops = [hulls.points(b)[:, 2].max() + hulls.voxel / 2 for b in hulls.body if len(b)]
    return float(np.percentile(tops, percentile)) - floor if tops else None


def subject_skeleton(motion: Motion | None, hulls: HullSet,
                     height: float | None = None) -> tuple[Skeleton, str]:
    """(skeleton, source): the mocap's ("mocap"), a body of ``height`` ("given"), or a body
    of the hull's standing height ("hull height"; the default body when the hulls are
    empty)."""
    if height is not None:
        if not 0.5 < height < 2.5:
            raise ValueError(f"subject height {height} m is not a human standing height")
        return body_skeleton(replace(_BODY, height=float(height), name="given")), "given"
    if motion is not None:
        return motion.skeleton, "mocap"
    h = hull_height(hulls)
    if h is None or not 0.5 < h < 2.5:
        return body_skeleton(_BODY), "default body (no usable hull height)"
    return body_skeleton(replace(_BODY, height=h, name="hull")), "hull height"


def _fill_missing(values: np.ndarray) -> np.ndarray:
    """(T, k) with NaN rows replaced by the nearest valid row's value (zeros if none)."""
    ok = np.isfinite(values).all(axis=1)
    if not ok.any():
        return np.zeros_like(values)
    idx = np.arange(len(values))
    nearest = np.flatnonzero(ok)[np.abs(idx[:, None] - np.flatnonzero(ok)[None]).argmin(1)]
    return values[nearest]


def root_trajectory(hulls: HullSet, poses: np.ndarray, skeleton: Skeleton,
                    floor: float = 0.0) -> np.ndarray:
    """(T, 3) the pelvis in the world: the hull centroid's x, y; z so that the pose's
    lowest joint sits at the ankle height above ``floor``."""
    n = len(poses)
    xy = np.full((n, 2), np.nan)
    for i in range(min(n, len(hulls))):
        if len(hulls.body[i]):
            xy[i] = hulls.body_points(i)[:, :2].mean(axis=0)
    lowest = forward_kinematics(skeleton, poses)[..., 2].min(axis=1)  # pelvis-relative
    ankle = _BODY.ankle_ratio * _STANDING_PER_SKELETON * skeleton.height()
    return np.column_stack([_fill_missing(xy), floor + ankle - lowest])


def world_track(result: TrackResult, hulls: HullSet, fps: float, motion: Motion | None = None,
                height: float | None = None) -> WorldTrack:
    """The ``WorldTrack`` of a track of a capture (its hulls, frame rate and mocap if any)."""
    skeleton, source = subject_skeleton(motion, hulls, height)
    root = root_trajectory(hulls, result.poses, skeleton)
    heading = (np.zeros(result.n_frames) if result.heading is None
               else np.deg2rad(np.nan_to_num(np.asarray(result.heading, dtype=float))))
    return WorldTrack(root, heading, skeleton, source, fps)
