"""Crossfaded T2 sequences: continuity, labels, untouched frames, bone lengths."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from hulltrack.motion.crossfade import (
    crossfade,
    dominant_labels,
    mean_heading,
    phase_offset,
    smoothstep_weights,
    transition_windows,
)
from hulltrack.motion.procedural import procedural_motion, transition_intervals
from hulltrack.motion.skeleton import PARENTS, Motion, forward_kinematics, remove_heading

TF = 15


def _turned(m: Motion, yaw: float, shift=(0.0, 0.0)) -> Motion:
    """The clip rotated by ``yaw`` about world z and shifted horizontally."""
    c, s = np.cos(yaw), np.sin(yaw)
    root = m.root.copy()
    root[:, :2] = m.root[:, :2] @ np.array([[c, s], [-s, c]]) + np.asarray(shift)
    return Motion(m.skeleton, remove_heading(m.poses, yaw=np.full(len(m), -yaw)), root, m.fps,
                  m.name, m.labels)


@pytest.fixture(scope="module")
def clips() -> list[Motion]:
    walk = procedural_motion("walk", 70, seed=1)
    jog = _turned(procedural_motion("jog", 60, seed=2, phase=0.3), 0.8, (3.0, -2.0))
    slow = _turned(procedural_motion("slow_walk", 50, seed=3), -1.9, (-1.0, 5.0))
    return [walk, jog, slow]


def _max_step(m: Motion) -> float:
    pos = m.positions()
    return float(np.linalg.norm(np.diff(pos, axis=0), axis=2).max())


def test_length_labels_and_windows(clips):
    out = crossfade(clips, TF)
    lengths = [len(c) for c in clips]
    assert len(out) == sum(lengths) - 2 * TF
    windows = transition_windows(lengths, TF)
    assert windows == [(70 - TF, 70), (70 + 60 - 2 * TF, 70 + 60 - TF)]
    # transition frames carry the action entered; the label changes are the windows
    assert transition_intervals(out.labels, TF) == windows
    for (a, b), entered in zip(windows, ("jog", "slow_walk")):
        assert set(out.labels[a:b]) == {entered}
        assert out.labels[a - 1] != entered
    assert out.labels[0] == "walk" and out.labels[-1] == "slow_walk"
    custom = crossfade(clips, TF, labels=["a", "b", "a"])
    assert sorted(set(custom.labels)) == ["a", "b"]
    assert custom.labels.count("b") == 60 - TF


@given(tf=st.integers(1, 30))
def test_dominant_labels_name_each_window_frame_by_the_larger_weight(tf):
    lengths = [2 * tf + 5, 2 * tf + 3, tf + 4]
    actions = ["walk", "jog", "walk"]
    # crossfade's labels: every window frame carries the action entered
    windows = transition_windows(lengths, tf)
    labels = [actions[0]] * (sum(lengths) - 2 * tf)
    for (a, _), entered in zip(windows, actions[1:]):
        labels[a:] = [entered] * (len(labels) - a)
    dom = dominant_labels(labels, tf)
    w = smoothstep_weights(tf)
    outside = np.ones(len(labels), dtype=bool)
    for (a, b), prev, entered in zip(windows, actions, actions[1:]):
        outside[a:b] = False
        assert dom[a:b] == [entered if wi >= 0.5 else prev for wi in w]
    assert [d for d, o in zip(dom, outside) if o] == [x for x, o in zip(labels, outside) if o]
    assert dominant_labels(labels[:windows[0][0]], tf) == labels[:windows[0][0]]


def test_continuous_joins(clips):
    out = crossfade(clips, TF)
    largest_within = max(_max_step(c) for c in clips)
    # equal up to rounding where the largest step lies inside a clip: compare with a tolerance
    bound = largest_within * (1 + 1e-9)
    assert _max_step(out) <= bound
    # also across the joins in isolation: every window step is within the bound
    pos = out.positions()
    step = np.linalg.norm(np.diff(pos, axis=0), axis=2).max(axis=1)
    for a, b in transition_windows([len(c) for c in clips], TF):
        assert step[a - 1:b].max() <= bound


def test_hard_cut_is_discontinuous_where_crossfade_is_not(clips):
    # the test above can fail: without blending the jog starts in another pose
    cut = crossfade(clips, 0)
    assert _max_step(cut) > max(_max_step(c) for c in clips)


def test_frames_away_from_windows_equal_aligned_sources(clips):
    out = crossfade(clips, TF)
    yaw0 = mean_heading(clips[0].poses)
    start = 0
    for k, c in enumerate(clips):
        head = TF if k > 0 else 0
        tail = len(c) - TF if k < len(clips) - 1 else len(c)
        seg = slice(start + head, start + tail)
        aligned = _turned(c, yaw0 - mean_heading(c.poses))
        np.testing.assert_allclose(out.positions(with_root=False)[seg],
                                   aligned.positions(with_root=False)[head:tail], atol=1e-9)
        np.testing.assert_allclose(out.root[seg, 2], c.root[head:tail, 2], atol=1e-12)
        # the horizontal root is the aligned clip's up to one constant offset
        off = out.root[seg, :2] - aligned.root[head:tail, :2]
        np.testing.assert_allclose(off, np.broadcast_to(off[0], off.shape), atol=1e-9)
        start += len(c) - TF
    # the first clip is not moved at all
    np.testing.assert_allclose(out.positions()[:len(clips[0]) - TF],
                               clips[0].positions()[:len(clips[0]) - TF], atol=1e-9)
    assert abs(mean_heading(clips[1].poses) - mean_heading(clips[0].poses)) > 0.5


def test_bone_lengths_are_the_first_skeletons(clips):
    out = crossfade(clips, TF)
    assert out.skeleton is clips[0].skeleton
    pos = out.positions()
    lengths = clips[0].skeleton.bone_lengths()
    for j, p in enumerate(PARENTS):
        if p >= 0:
            d = np.linalg.norm(pos[:, j] - pos[:, p], axis=1)
            np.testing.assert_allclose(d, lengths[j], atol=1e-9)


@given(st.integers(1, 120))
def test_window_weights_rise_inside_zero_one_symmetrically(tf):
    w = smoothstep_weights(tf)
    assert len(w) == tf and np.all(np.diff(w) > 0)
    assert 0 < w[0] and w[-1] < 1  # never exactly one clip
    np.testing.assert_allclose(w + w[::-1], 1.0, atol=1e-12)


def test_window_weights_and_midpoint(clips):
    w = smoothstep_weights(TF)
    assert 0 < w[0] < 0.05 and 0.95 < w[-1] < 1
    # the middle window frame is the slerp halfway between the two aligned clips' frames
    a, b = clips[0], clips[1]
    out = crossfade([a, b], TF)
    mid = TF // 2
    i = len(a) - TF + mid
    b_al = _turned(b, mean_heading(a.poses) - mean_heading(b.poses))
    from scipy.spatial.transform import Rotation

    ra = Rotation.from_rotvec(a.poses[i].reshape(-1, 3))
    rb = Rotation.from_rotvec(b_al.poses[mid].reshape(-1, 3))
    r = Rotation.from_rotvec(out.poses[i].reshape(-1, 3))
    # geodesic distances to both ends add up to the distance between them (on the arc)
    d_ab = (ra.inv() * rb).magnitude()
    np.testing.assert_allclose((ra.inv() * r).magnitude() + (r.inv() * rb).magnitude(), d_ab,
                               atol=1e-9)
    np.testing.assert_allclose((ra.inv() * r).magnitude(), w[mid] * d_ab, atol=1e-9)


def test_phase_offset_finds_the_shared_frames():
    m = procedural_motion("walk", 150, seed=4)
    a, b = m.slice(0, 60), m.slice(30, 110)
    assert phase_offset(a, b, TF, search=40) == 15  # a's last frames are b's frames 15..29


def test_bad_input():
    walk = procedural_motion("walk", 40, seed=0)
    short = procedural_motion("jog", 20, seed=0)
    with pytest.raises(ValueError, match="needs at least 30"):
        crossfade([walk, short, walk], TF)
    with pytest.raises(ValueError, match="no clips"):
        crossfade([], TF)
    with pytest.raises(ValueError, match="fps"):
        crossfade([walk, procedural_motion("jog", 40, fps=60.0)], TF)
    with pytest.raises(ValueError, match="labels"):
        crossfade([walk, walk], TF, labels=["walk"])


def test_real_subject_clips(shared_data):
    """Subject 2's walk and jog (CMU 02_01, 02_03): continuous, skeleton kept."""
    from hulltrack.motion.mocap import load_mocap

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        walk = load_mocap(shared_data / "mocap/cmu/002/02_01.bvh")
        jog = load_mocap(shared_data / "mocap/cmu/002/02_03.bvh")
    jog = jog.slice(phase_offset(walk, jog, TF), len(jog))
    out = crossfade([walk, jog], TF, labels=["walk", "jog"])
    assert len(out) == len(walk) + len(jog) - TF
    # equal up to rounding where the largest step lies inside a clip: with a tolerance
    assert _max_step(out) <= max(_max_step(walk), _max_step(jog)) * (1 + 1e-9)
    np.testing.assert_allclose(forward_kinematics(out.skeleton, out.poses[:1]),
                               forward_kinematics(walk.skeleton, walk.poses[:1]))
