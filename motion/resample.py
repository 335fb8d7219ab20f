"""Resampling a canonical Motion to another frame rate: slerp of joint rotations, linear root.

The capture frame rate is 30 fps (paper Sec. 5); CMU mocap is 120 fps, Bandai Namco 30 fps.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from hulltrack.motion.skeleton import N_JOINTS, POSE_DIM, Motion


def continuous_rotvecs(rotations: np.ndarray | Rotation) -> np.ndarray:
    """Rotation vectors of a rotation sequence without the jumps of the angle wrap.

    ``as_rotvec`` returns angles in [0, pi], so a joint turning through 180 degrees (a subject
    walking towards -x has its pelvis there) flips its axis from one frame to the next. Here
    the axis is kept continuous (an axis flip is a sign change of the angle) and the angle is
    unwrapped, so a pirouette's pelvis angle runs on past 2 pi.

    Parameters
    ----------
    rotations : (T, ..., 3) rotation vectors, (T, ..., 4) quaternions or a Rotation of shape
        (T, ...); time is the first axis.

    Returns
    -------
    (T, ..., 3) rotation vectors describing the same rotations; the first frame has angles in
    [0, pi].
    """
    if isinstance(rotations, Rotation):
        q = np.asarray(rotations.as_quat(), dtype=np.float64)
    else:
        arr = np.asarray(rotations, dtype=np.float64)
        q = Rotation.from_rotvec(arr.reshape(-1, 3)).as_quat().reshape(*arr.shape[:-1], 4) \
            if arr.shape[-1] == 3 else arr.copy()
    if q.ndim == 1:
        q = q[None]
    q = q * np.where(q[..., 3:] < 0, -1.0, 1.0)  # angles in [0, pi]
    xyz, w = q[..., :3], q[..., 3]
    n = np.linalg.norm(xyz, axis=-1)
    angle = 2.0 * np.arctan2(n, w)
    valid = n > 1e-12
    axis = np.where(valid[..., None], xyz / np.where(valid, n, 1.0)[..., None], 0.0)
    # an identity rotation has no axis: carry the last defined one forward (any axis will do)
    idx = np.where(valid, np.arange(len(q)).reshape((-1,) + (1,) * (q.ndim - 2)), 0)
    idx = np.maximum.accumulate(idx, axis=0)
    axis = np.take_along_axis(axis, idx[..., None], axis=0)
    axis = np.where(np.linalg.norm(axis, axis=-1, keepdims=True) > 0, axis, [1.0, 0.0, 0.0])
    if len(q) > 1:
        dots = np.sum(axis[1:] * axis[:-1], axis=-1)
        sign = np.concatenate([np.ones_like(dots[:1]),
                               np.cumprod(np.where(dots < 0, -1.0, 1.0), axis=0)])
        axis = axis * sign[..., None]
        angle = np.unwrap(angle * sign, period=2.0 * np.pi, axis=0)
    return axis * angle[..., None]


def nearest_indices(src_times: np.ndarray, new_times: np.ndarray) -> np.ndarray:
    """Index of the nearest source time for every new time (both increasing)."""
    right = np.clip(np.searchsorted(src_times, new_times), 1, len(src_times) - 1)
    left = right - 1
    pick_right = (src_times[right] - new_times) < (new_times - src_times[left])
    return np.where(pick_right, right, left)


def resample(motion: Motion, fps: float = 30.0, times: np.ndarray | None = None) -> Motion:
    """The motion at ``fps`` frames per second.

    Parameters
    ----------
    motion : Motion
    fps : float
        Target frame rate (30, the capture rate, by default).
    times : (T,) array, optional
        Time (seconds) of every frame of ``motion`` when the rows are not evenly spaced (frames
        were dropped); by default ``arange(T) / motion.fps``.

    Returns
    -------
    Motion
        Frames at ``t0 + k / fps`` for every k with ``t0 + k / fps <= t_last`` (t0, t_last the
        first and last source times): joint rotations by slerp (scipy ``Slerp``, per joint),
        the root linearly, labels from the nearest source frame.
    """
    if not fps > 0:
        raise ValueError(f"motion {motion.name!r}: fps must be positive, got {fps}")
    t = len(motion)
    if times is None:
        if fps == motion.fps:
            return Motion(motion.skeleton, motion.poses.copy(), motion.root.copy(), fps,
                          motion.name, None if motion.labels is None else list(motion.labels))
        src_t = np.arange(t) / motion.fps
    else:
        src_t = np.asarray(times, dtype=np.float64)
        if src_t.shape != (t,):
            raise ValueError(f"motion {motion.name!r}: {src_t.shape} times for {t} frames")
    if t and not np.all(np.diff(src_t) > 0):
        raise ValueError(f"motion {motion.name!r}: frame times must increase")
    if t < 2:
        return Motion(motion.skeleton, motion.poses.copy(), motion.root.copy(), fps,
                      motion.name, None if motion.labels is None else list(motion.labels))
    n = int(np.floor((src_t[-1] - src_t[0]) * fps + 1e-6)) + 1
    new_t = np.minimum(src_t[0] + np.arange(n) / fps, src_t[-1])
    rot = motion.poses.reshape(t, N_JOINTS, 3)
    quats = np.empty((n, N_JOINTS, 4))
    for j in range(N_JOINTS):  # Slerp takes one leading dimension: one joint at a time
        quats[:, j] = Slerp(src_t, Rotation.from_rotvec(rot[:, j]))(new_t).as_quat()
    poses = continuous_rotvecs(quats).reshape(n, POSE_DIM)
    root = np.stack([np.interp(new_t, src_t, motion.root[:, k]) for k in range(3)], axis=1)
    labels = None
    if motion.labels is not None:
        labels = [motion.labels[i] for i in nearest_indices(src_t, new_t)]
    return Motion(motion.skeleton, poses, root, float(fps), motion.name, labels)
