"""RMS joint error (mm) against hand computations; pose_error on a skeleton; action accuracy."""

from __future__ import annotations

import numpy as np
import pytest

from hulltrack.motion.skeleton import N_JOINTS, POSE_DIM, Skeleton, forward_kinematics
from hulltrack.tracker.metrics import (
    action_accuracy,
    per_action_rms_mm,
    per_frame_error_mm,
    pose_error,
    rms_mm,
    transition_mask,
)


def _skeleton() -> Skeleton:
    rng = np.random.default_rng(0)
    off = rng.normal(scale=0.1, size=(N_JOINTS, 3))
    off[0] = 0.0
    return Skeleton(off, "test")


def test_rms_closed_form():
    true = np.zeros((2, N_JOINTS, 3))
    pred = np.zeros((2, N_JOINTS, 3))
    pred[0, :, 0] = 0.010  # every joint 10 mm off in frame 0
    pred[1, 0, 2] = 0.017  # one joint 17 mm off in frame 1
    np.testing.assert_allclose(per_frame_error_mm(pred, true), [10.0, np.sqrt(17**2 / 17)])
    expected = np.sqrt((17 * 100 + 17**2) / 34)
    assert rms_mm(pred, true) == pytest.approx(expected)


def test_rms_rejects_bad_input():
    with pytest.raises(ValueError):
        rms_mm(np.zeros((2, 17, 3)), np.zeros((3, 17, 3)))
    bad = np.zeros((2, 17, 3))
    bad[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match="frame 1"):
        rms_mm(bad, np.zeros((2, 17, 3)))


def test_pose_error_heading_and_skeleton():
    skel = _skeleton()
    rng = np.random.default_rng(1)
    poses = rng.normal(scale=0.3, size=(5, POSE_DIM))
    poses[:, :3] = 0.0
    # the truth carries a heading (a yaw of the pelvis); the estimate is heading-free
    yawed = poses.copy()
    yawed[:, 2] = 0.8
    err = pose_error(skel, poses, yawed)
    assert err.rms_mm < 1e-6
    # a known perturbation: rotate one leaf joint's parent by a small angle
    est = poses.copy()
    est[:, 3 * 12 + 0] += 0.1  # lelbow local rotation: moves the wrist only
    err = pose_error(skel, est, poses)
    pe = forward_kinematics(skel, est)
    pt = forward_kinematics(skel, poses)
    assert err.rms_mm == pytest.approx(rms_mm(pe, pt))
    assert err.rms_mm > 0
    # only the wrist (joint 13) moves
    moved = np.linalg.norm(err.est_positions - err.true_positions, axis=2).max(0)
    assert np.all(moved[np.arange(17) != 13] < 1e-12) and moved[13] > 0


def test_transition_mask_and_accuracy():
    lab = ["walk"] * 5 + ["jog"] * 5
    m = transition_mask(lab, 2)
    np.testing.assert_array_equal(np.flatnonzero(m), [3, 4, 5, 6])
    assert not transition_mask(lab, 0).any()
    sel = ["walk"] * 4 + ["jog", "walk"] + ["jog"] * 4  # wrong at frames 4, 5
    assert action_accuracy(sel, lab) == pytest.approx(0.8)
    assert action_accuracy(sel, lab, margin=2) == pytest.approx(1.0)
    assert np.isnan(action_accuracy(["a", "b"], ["a", "b"], margin=5))


def test_per_action_rms():
    skel = _skeleton()
    poses = np.zeros((4, POSE_DIM))
    est = poses.copy()
    est[2:, 3 * 12] = 0.2
    err = pose_error(skel, est, poses)
    r = per_action_rms_mm(err, ["a", "a", "b", "b"])
    assert r["a"] == pytest.approx(0.0, abs=1e-9)
    assert r["b"] == pytest.approx(err.rms_mm * np.sqrt(2))
