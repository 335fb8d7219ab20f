"""The procedural motions: plausible, seeded, continuous, on the canonical skeleton."""

from __future__ import annotations

import numpy as np
import pytest

from hulltrack.motion.procedural import (
    ACTIONS,
    DANCES,
    GAITS,
    SUBJECTS,
    BodyParams,
    action_cadence,
    action_speed,
    body_skeleton,
    procedural_motion,
    procedural_sequence,
    transition_intervals,
)
from hulltrack.motion.skeleton import JOINT_INDEX, PARENTS, POSE_DIM

J = JOINT_INDEX
FPS = 30.0


def _bone_lengths(pos: np.ndarray) -> np.ndarray:
    """(T, 16) lengths of the bones in positions (T, 17, 3)."""
    child = np.array([c for c, p in enumerate(PARENTS) if p >= 0])
    parent = np.array([PARENTS[c] for c in child])
    return np.linalg.norm(pos[:, child] - pos[:, parent], axis=2)


def _angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    cos = np.sum(u * v, axis=-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _knee_flexion(pos: np.ndarray, side: str = "l") -> np.ndarray:
    thigh = pos[:, J[f"{side}knee"]] - pos[:, J[f"{side}hip"]]
    shank = pos[:, J[f"{side}ankle"]] - pos[:, J[f"{side}knee"]]
    return _angle(thigh, shank)


def _elbow_flexion(pos: np.ndarray, side: str = "l") -> np.ndarray:
    upper = pos[:, J[f"{side}elbow"]] - pos[:, J[f"{side}shoulder"]]
    fore = pos[:, J[f"{side}wrist"]] - pos[:, J[f"{side}elbow"]]
    return _angle(upper, fore)


def test_body_skeleton_proportions():
    body = BodyParams()
    skel = body_skeleton(body)
    rest = skel.rest_positions()
    # rest pose: upright, the left side towards +y, arms hanging
    assert rest[J["head"], 2] > rest[J["neck"], 2] > rest[J["thorax"], 2] > 0
    assert rest[J["lhip"], 1] > 0 > rest[J["rhip"], 1]
    assert rest[J["lshoulder"], 1] > 0 > rest[J["rshoulder"], 1]
    assert rest[J["lwrist"], 2] < rest[J["lelbow"], 2] < rest[J["lshoulder"], 2]
    np.testing.assert_allclose(rest[J["lshoulder"], 1] - rest[J["rshoulder"], 1],
                               body.shoulder_width)
    np.testing.assert_allclose(rest[J["lhip"], 1] - rest[J["rhip"], 1], body.hip_width)
    # hip joint at leg_ratio * height above the floor when the ankles are at ankle_height
    hip_above_ankle = rest[J["lhip"], 2] - rest[J["lankle"], 2]
    np.testing.assert_allclose(hip_above_ankle + body.ankle_height, body.leg_ratio * body.height)
    # standing height: ankle height + ankle-to-head-joint span + the head above its joint
    assert 0.85 * body.height < skel.height() + body.ankle_height < 0.95 * body.height


def test_two_bodies_same_angles_different_skeletons():
    train, test = SUBJECTS["train"], SUBJECTS["test2"]
    a = procedural_motion("walk", 60, body=train, seed=4)
    b = procedural_motion("walk", 60, body=test, seed=4)
    np.testing.assert_array_equal(a.poses, b.poses)
    assert not np.allclose(a.skeleton.offsets, b.skeleton.offsets)
    assert a.skeleton.name == "train" and b.skeleton.name == "test2"
    # a shorter subject: shorter legs, so the pelvis rides lower
    assert b.skeleton.height() < a.skeleton.height()
    assert b.root[:, 2].mean() < a.root[:, 2].mean()
    # same angles on another body: every bone keeps the other body's length
    np.testing.assert_allclose(_bone_lengths(b.positions()),
                               np.broadcast_to(b.skeleton.bone_lengths()[1:], (60, 16)),
                               atol=1e-9)


@pytest.mark.parametrize("action", ACTIONS)
def test_bone_lengths_constant_and_labels(action):
    m = procedural_motion(action, 90, seed=1)
    assert m.poses.shape == (90, POSE_DIM) and m.root.shape == (90, 3)
    assert m.labels == [action] * 90
    lengths = _bone_lengths(m.positions())
    np.testing.assert_allclose(lengths, np.broadcast_to(m.skeleton.bone_lengths()[1:], lengths.shape),
                               atol=1e-9)


@pytest.mark.parametrize("action,speed", [("walk", 1.3), ("slow_walk", 0.9), ("fast_walk", 1.9),
                                          ("stride", 1.6), ("jog", 3.0)])
def test_root_speed_as_designed(action, speed):
    m = procedural_motion(action, 300, seed=2)
    v = np.diff(m.root, axis=0) * FPS
    assert abs(v[:, 0].mean() - speed) < 0.05 * speed
    assert np.all(v[:, 0] > 0)                      # always forward
    assert np.abs(m.root[:, 1]).max() < 0.05        # only a small lateral sway
    assert action_speed(action) == pytest.approx(speed)


def test_stride_takes_long_steps_and_jog_fast_ones():
    stride_len = {a: action_speed(a) / action_cadence(a) for a in GAITS}
    assert stride_len["stride"] > stride_len["fast_walk"] > stride_len["walk"] > stride_len["slow_walk"]
    assert action_cadence("jog") > action_cadence("fast_walk") > action_cadence("walk")


def test_stop_and_start_stands_and_walks():
    m = procedural_motion("stop_and_start", 300, seed=0)
    v = np.diff(m.root[:, 0]) * FPS
    assert v.min() < 0.02                          # standing still
    assert v.max() > 1.1                           # walking
    standing = v < 0.02
    # while standing the body is (nearly) motionless
    pos = m.positions(with_root=False)
    step = np.linalg.norm(np.diff(pos, axis=0), axis=2).max(axis=1)
    assert step[standing].max() < 0.2 * step[~standing].max()


@pytest.mark.parametrize("action", ACTIONS)
def test_feet_touch_the_floor_every_cycle(action):
    body = BodyParams()
    m = procedural_motion(action, 240, seed=3, body=body)
    ank = m.positions()[:, [J["lankle"], J["rankle"]], 2].min(axis=1)
    assert ank.min() >= body.ankle_height - 1e-9   # never through the floor
    period = round(FPS / action_cadence(action))
    if action == "stop_and_start":
        period = int(4.8 * FPS)
    for start in range(0, len(m) - period + 1, period):
        assert ank[start:start + period].min() == pytest.approx(body.ankle_height, abs=2e-3)


def test_gait_biomechanics():
    pos = {a: procedural_motion(a, 150, seed=5).positions(with_root=False)
           for a in ("slow_walk", "walk", "fast_walk", "jog")}
    # the arms swing counter to the legs: left wrist forward when the left ankle is back
    w = pos["walk"]
    ankle_x = w[:, J["lankle"], 0] - w[:, J["lhip"], 0]
    wrist_x = w[:, J["lwrist"], 0] - w[:, J["lshoulder"], 0]
    assert np.corrcoef(ankle_x, wrist_x)[0, 1] < -0.8
    # the torso leans forward more with speed
    lean = {a: np.degrees(np.arctan2(p[:, J["neck"], 0] - p[:, J["pelvis"], 0],
                                     p[:, J["neck"], 2] - p[:, J["pelvis"], 2])).mean()
            for a, p in pos.items()}
    assert 0 < lean["slow_walk"] < lean["walk"] < lean["fast_walk"] < lean["jog"]
    # jogging: more knee flexion and bent elbows
    assert _knee_flexion(pos["jog"]).max() > 90 > _knee_flexion(pos["walk"]).max() > 45
    assert _elbow_flexion(pos["jog"]).mean() > 70
    assert _elbow_flexion(pos["walk"]).mean() < 30


def test_dances_move_the_arms_in_place():
    for action in DANCES:
        m = procedural_motion(action, 120, seed=0)
        assert np.ptp(m.root[:, 0]) < 1e-9        # no walking
        pos = m.positions(with_root=False)
        top = pos[:, J["head"], 2]
        lw, rw = pos[:, J["lwrist"], 2], pos[:, J["rwrist"], 2]
        if action in ("wave_both", "wave_left", "raise_both"):
            assert (lw > top).any() and (lw < pos[:, J["pelvis"], 2] + 0.3).any()
        if action in ("wave_both", "wave_right", "raise_both"):
            assert (rw > top).any()
        if action == "wave_left":
            assert (rw < pos[:, J["thorax"], 2]).all()
        if action == "wave_right":
            assert (lw < pos[:, J["thorax"], 2]).all()


def test_seeded_determinism_and_variation():
    a = procedural_motion("jog", 120, seed=7)
    b = procedural_motion("jog", 120, seed=7)
    c = procedural_motion("jog", 120, seed=8)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.root, b.root)
    assert not np.allclose(a.poses, c.poses)
    # not exactly periodic: a strictly periodic gait would advance equally in every second
    adv = np.diff(procedural_motion("walk", 301, seed=7).root[::30, 0])
    assert adv.std() / adv.mean() > 0.005
    # the phase parameter shifts the cycle: phase 0.5 swaps the legs
    p0 = procedural_motion("walk", 1, seed=0).positions(with_root=False)[0]
    p5 = procedural_motion("walk", 1, seed=0, phase=0.5).positions(with_root=False)[0]
    np.testing.assert_allclose(p0[J["lknee"], 0], p5[J["rknee"], 0], atol=0.02)


def test_sequence_labels_transitions_and_continuity():
    segs = [("walk", 60), ("jog", 60), ("fast_walk", 60), ("wave_both", 60)]
    m = procedural_sequence(segs, seed=1, transition_frames=15)
    assert len(m) == 240
    assert m.labels == ["walk"] * 60 + ["jog"] * 60 + ["fast_walk"] * 60 + ["wave_both"] * 60
    trans = transition_intervals(m.labels, 15)
    assert trans == [(60, 75), (120, 135), (180, 195)]
    pos = m.positions()
    step = np.linalg.norm(np.diff(pos, axis=0), axis=2).max(axis=1)  # step[k]: frame k -> k+1
    lengths = _bone_lengths(pos)
    np.testing.assert_allclose(lengths, np.broadcast_to(m.skeleton.bone_lengths()[1:], lengths.shape),
                               atol=1e-9)
    for (start, stop), (prev, _), (cur, _) in zip(trans, segs[:-1], segs[1:]):
        within = max(np.linalg.norm(np.diff(procedural_motion(a, 90, seed=1).positions(), axis=0),
                                    axis=2).max() for a in (prev, cur))
        # no joint jumps more at a transition than the two actions move within themselves
        # (equal up to rounding where the largest step is one of an action's own: a tolerance)
        assert step[start - 1:stop].max() <= within * (1 + 1e-9)
    # the blend really happens over the window: the frames inside differ from both actions
    walk = procedural_sequence([("walk", 120)], seed=1, transition_frames=15)
    jog_part = procedural_sequence([("jog", 120)], seed=1, transition_frames=15)
    k = 67
    assert not np.allclose(m.poses[k], walk.poses[k]) and not np.allclose(m.poses[k], jog_part.poses[k])
    np.testing.assert_allclose(m.poses[50], walk.poses[50])  # before the transition: pure walk
    # root continuous, its forward speed ramps between the two actions' speeds
    v = np.diff(m.root[:, 0]) * FPS
    assert np.abs(np.diff(v)).max() < 0.5
    feet = pos[:, [J["lankle"], J["rankle"]], 2].min(axis=1)
    assert feet.min() >= BodyParams().ankle_height - 1e-9


def test_transition_intervals_cut_short():
    labels = ["a"] * 5 + ["b"] * 3 + ["c"] * 10 + ["c"] * 4
    assert transition_intervals(labels, 4) == [(5, 8), (8, 12)]
    assert transition_intervals(["walk"] * 10, 15) == []


def test_bad_input():
    with pytest.raises(ValueError, match="unknown procedural action 'moonwalk'"):
        procedural_motion("moonwalk", 10)
    with pytest.raises(ValueError, match="segment 1 .*fewer than transition_frames"):
        procedural_sequence([("walk", 30), ("jog", 10)], transition_frames=15)
    with pytest.raises(ValueError, match="positive integer frame count"):
        procedural_sequence([("walk", 0)])
    with pytest.raises(ValueError, match="height must be positive"):
        BodyParams(height=-1.0)
    with pytest.raises(ValueError, match="no segments"):
        procedural_sequence([])
