"""Error metrics of a track: the paper's RMS joint error (Sec. 6) and action accuracy.

The paper reports "the RMS error of all joint positions over all frames, in mm". Here: joint
positions are root-relative (pelvis at the origin; the tracker estimates heading-free,
root-relative poses) and computed on the *test subject's own skeleton* by forward kinematics,
so that limb lengths never enter the error; the truth is made heading-free
(``remove_heading``) as the GPDM's training poses are. RMS over all joints of all frames:

    RMS = sqrt( mean_{t, j} || p_est(t, j) - p_true(t, j) ||^2 )        (metres -> mm)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from hulltrack.motion.skeleton import (
    N_JOINTS,
    POSE_DIM,
    Skeleton,
    forward_kinematics,
    heading,
    remove_heading,
)

__all__ = [
    "PoseError",
    "action_accuracy",
    "heading_error_deg",
    "per_action_rms_mm",
    "per_frame_error_mm",
    "pose_error",
    "rms_mm",
    "transition_mask",
]


def _check_positions(pred: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    true = np.asarray(true, dtype=np.float64)
    if pred.shape != true.shape or pred.ndim != 3 or pred.shape[1:] != (N_JOINTS, 3):
        raise ValueError(f"joint positions must both be (T, {N_JOINTS}, 3), got {pred.shape} "
                         f"and {true.shape}")
    if pred.shape[0] == 0:
        raise ValueError("no frames to compare")
    for name, a in (("estimate", pred), ("truth", true)):
        bad = np.flatnonzero(~np.all(np.isfinite(a), axis=(1, 2)))
        if bad.size:
            raise ValueError(f"{name} joint positions are non-finite at frame {int(bad[0])}")
    return pred, true


def per_frame_error_mm(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """(T,) per-frame RMS over the 17 joints, mm (the paper's Fig. 14 curve).

    Parameters
    ----------
    pred, true : (T, 17, 3) root-relative joint positions, metres.
    """
    pred, true = _check_positions(pred, true)
    return 1000.0 * np.sqrt(np.mean(np.sum((pred - true) ** 2, axis=2), axis=1))


def rms_mm(pred: np.ndarray, true: np.ndarray) -> float:
    """The paper's RMS error of all joint positions over all frames, mm."""
    pred, true = _check_positions(pred, true)
    return float(1000.0 * np.sqrt(np.mean(np.sum((pred - true) ** 2, axis=2))))


class PoseError:
    """Joint positions and errors of an estimated pose sequence against the truth.

    Attributes
    ----------
    est_positions, true_positions : (T, 17, 3) root-relative, metres.
    per_frame_mm : (T,) per-frame RMS over joints, mm.
    rms_mm : float, RMS over all joints and frames, mm.
    """

    def __init__(self, est_positions: np.ndarray, true_positions: np.ndarray) -> None:
        self.est_positions = est_positions
        self.true_positions = true_positions
        self.per_frame_mm = per_frame_error_mm(est_positions, true_positions)
        self.rms_mm = rms_mm(est_positions, true_positions)

    def __repr__(self) -> str:
        return f"PoseError(rms_mm={self.rms_mm:.2f}, frames={len(self.per_frame_mm)})"


def pose_error(skeleton: Skeleton, est_poses: np.ndarray, true_poses: np.ndarray) -> PoseError:
    """RMS joint error of estimated heading-free poses on the test subject's skeleton.

    Parameters
    ----------
    skeleton : the test subject's skeleton (its limb lengths, not the training subject's).
    est_poses : (T, 51) estimated poses (heading-free, as the tracker returns them; their
        heading is removed again, which is a no-op on heading-free poses).
    true_poses : (T, 51) ground-truth poses (any heading: removed here).

    Returns
    -------
    PoseError with the positions, the per-frame curve and the RMS (mm).
    """
    est = np.asarray(est_poses, dtype=np.float64)
    true = np.asarray(true_poses, dtype=np.float64)
    if est.ndim != 2 or est.shape[1] != POSE_DIM or est.shape != true.shape:
        raise ValueError(f"poses must both be (T, {POSE_DIM}), got {est.shape} and {true.shape}")
    pe = forward_kinematics(skeleton, remove_heading(est))
    pt = forward_kinematics(skeleton, remove_heading(true))
    return PoseError(pe, pt)


def transition_mask(labels: Sequence[str], margin: int) -> np.ndarray:
    """(T,) bool, True for frames within ``margin`` frames of a change of label.

    A change between frames t-1 and t marks frames t-margin .. t+margin-1 (so margin=0 marks
    nothing).
    """
    lab = np.asarray(list(labels))
    T = len(lab)
    near = np.zeros(T, dtype=bool)
    if margin <= 0 or T < 2:
        return near
    for t in np.flatnonzero(lab[1:] != lab[:-1]) + 1:  # one pass per transition, not per frame
        near[max(0, t - margin):min(T, t + margin)] = True
    return near


def action_accuracy(selected: Sequence[str], true_labels: Sequence[str], margin: int = 0) -> float:
    """Fraction of frames whose selected action equals the true label.

    Parameters
    ----------
    selected : (T,) selected action names (``TrackResult.selected_action``).
    true_labels : (T,) true per-frame labels.
    margin : frames within this distance of a change of the true label are left out
        (``transition_mask``); 0 keeps every frame.

    Returns
    -------
    float in [0, 1]; NaN when no frame is left.
    """
    sel = np.asarray(list(selected))
    lab = np.asarray(list(true_labels))
    if sel.shape != lab.shape:
        raise ValueError(f"{len(sel)} selected actions for {len(lab)} labels")
    keep = ~transition_mask(lab, margin)
    if not keep.any():
        return float("nan")
    return float(np.mean(sel[keep] == lab[keep]))


def per_action_rms_mm(err: PoseError, true_labels: Sequence[str]) -> dict[str, float]:
    """RMS (mm) over the frames of each true action label."""
    lab = np.asarray(list(true_labels))
    if len(lab) != len(err.per_frame_mm):
        raise ValueError(f"{len(lab)} labels for {len(err.per_frame_mm)} frames")
    sq = np.mean(np.sum((err.est_positions - err.true_positions) ** 2, axis=2), axis=1)
    return {str(a): float(1000.0 * np.sqrt(sq[lab == a].mean())) for a in np.unique(lab)}


def heading_error_deg(est_heading_deg: np.ndarray, true_poses: np.ndarray) -> np.ndarray:
    """(T,) |estimated - true| heading in degrees, wrapped to [0, 180]: the tracked heading
    (``TrackResult.heading``) against the pelvis yaw of the true poses (``heading``); NaN
    where the estimate is NaN (no evidence)."""
    est = np.asarray(est_heading_deg, dtype=np.float64).reshape(-1)
    true = np.degrees(heading(np.asarray(true_poses, dtype=np.float64)))
    if est.shape != true.shape:
        raise ValueError(f"{len(est)} headings for {len(true)} true poses")
    return np.abs((est - true + 180.0) % 360.0 - 180.0)
