"""The shape-context bank's view (tools.view_choice): known answers and invariances."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.tools.view_choice import MARGIN, choose_view, clip_frame_ids, pose_separation_mm


def _two_takes(n: int = 30, offset: float = 0.01):
    """Two clips of one 1-D pose path: clip 1 is clip 0 shifted by ``offset`` metres on
    every joint coordinate along x. Joint positions (2n, 17, 3)."""
    t = np.linspace(0.0, 1.0, n)
    base = np.zeros((n, 17, 3))
    base[:, :, 0] = t[:, None]
    base[:, :, 1] = np.sin(3 * t)[:, None]
    pos = np.concatenate([base, base + np.array([offset, 0.0, 0.0])])
    clip, frame = clip_frame_ids([n, n])
    return pos, clip, frame


def test_a_feature_that_is_the_pose_matches_the_same_pose_in_the_other_take():
    pos, clip, frame = _two_takes(offset=0.01)
    feats = pos[:, 0, :2]  # the path's own coordinates: the nearest frame is the same t
    # each frame's match is the other take's frame of the same t (its own take's neighbours
    # within the window are left out): 10 mm on every joint
    assert pose_separation_mm(feats, pos, clip, frame, window=10) == pytest.approx(10.0, rel=1e-9)


def test_an_uninformative_view_loses_to_an_informative_one():
    pos, clip, frame = _two_takes(offset=0.01)
    rng = np.random.default_rng(0)
    good = pos[:, 0, :2] + 1e-4 * rng.normal(size=(len(pos), 2))
    noise = rng.normal(size=(len(pos), 5))
    best, scores = choose_view({"camA": noise, "camB": good}, pos, clip, frame)
    assert best == "camB"
    assert scores["camB"] == pytest.approx(10.0, rel=0.05)
    assert scores["camA"] > 5 * scores["camB"]


def test_the_first_camera_stays_unless_another_is_clearly_better():
    pos, clip, frame = _two_takes(offset=0.01)
    rng = np.random.default_rng(1)
    good = pos[:, 0, :2]
    noise = rng.normal(size=(len(pos), 5))
    s_noise = pose_separation_mm(noise, pos, clip, frame)
    s_good = pose_separation_mm(good, pos, clip, frame)
    ratio = s_good / s_noise
    assert ratio < 0.5
    # a clearly better second camera replaces the first; asked for more than it gains, not
    best, _ = choose_view({"cam0": noise, "cam1": good}, pos, clip, frame)
    assert best == "cam1"
    best, _ = choose_view({"cam0": noise, "cam1": good}, pos, clip, frame,
                          margin=1.0 - 0.5 * ratio)
    assert best == "cam0"
    # a near tie keeps the first camera even where the other scores a little lower
    near = good + 1e-3 * rng.normal(size=good.shape)
    scores = choose_view({"cam0": near, "cam1": good}, pos, clip, frame)[1]
    assert abs(scores["cam1"] - scores["cam0"]) < MARGIN * scores["cam0"]
    assert choose_view({"cam0": near, "cam1": good}, pos, clip, frame)[0] == "cam0"


def test_ties_go_to_the_earlier_camera_and_no_admissible_match_loses():
    pos, clip, frame = _two_takes()
    f = pos[:, 0, :2]
    assert choose_view({"cam1": f, "cam0": f.copy()}, pos, clip, frame)[0] == "cam1"
    one_clip = np.zeros(len(pos), dtype=int)
    # one clip and a window wider than it: no frame has a match
    assert np.isnan(pose_separation_mm(f, pos, one_clip, np.arange(len(pos)), window=len(pos)))
    best, scores = choose_view({"cam0": f, "cam1": f}, pos, one_clip, np.arange(len(pos)),
                               window=len(pos))
    assert best == "cam0" and all(np.isnan(v) for v in scores.values())


def test_a_pose_seen_again_in_the_same_clip_is_a_match_beyond_the_window():
    # one clip of a pose that goes out and comes back: every frame but the turning point has
    # a twin of the same pose on the way back, 2 |20 - k| frames away
    n = 41
    t = np.concatenate([np.linspace(0, 1, 21), np.linspace(1, 0, 21)[1:]])
    pos = np.zeros((n, 17, 3))
    pos[:, :, 0] = t[:, None]
    feats = t[:, None].copy()
    clip, frame = np.zeros(n, dtype=int), np.arange(n)
    step = 1000.0 * 0.05  # mm between neighbouring frames
    # window 0: each frame's twin (0 mm), and for the turning point a neighbour (one step)
    assert pose_separation_mm(feats, pos, clip, frame, window=0) == pytest.approx(
        step / np.sqrt(n), rel=1e-9)
    # window 40: nothing left to match in a 41-frame clip
    assert np.isnan(pose_separation_mm(feats, pos, clip, frame, window=40))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scale=st.floats(0.01, 100.0))
def test_the_score_ignores_frame_order_and_feature_units(seed, scale):
    rng = np.random.default_rng(seed)
    pos, clip, frame = _two_takes(n=20)
    feats = np.concatenate([pos[:, 0, :2], rng.normal(size=(len(pos), 3))], axis=1)
    ref = pose_separation_mm(feats, pos, clip, frame)
    perm = rng.permutation(len(pos))
    assert pose_separation_mm(feats[perm], pos[perm], clip[perm], frame[perm]) == \
        pytest.approx(ref, rel=1e-9)
    # the features' units and origin (normalized as the bank does)
    assert pose_separation_mm(feats * scale + 3.0, pos, clip, frame) == pytest.approx(ref,
                                                                                    rel=1e-6)


def test_clip_frame_ids_lay_clips_out_one_after_another():
    clip, frame = clip_frame_ids([3, 2], first_clip=4)
    assert clip.tolist() == [4, 4, 4, 5, 5]
    assert frame.tolist() == [0, 1, 2, 0, 1]


def test_mismatched_inputs_are_refused():
    pos, clip, frame = _two_takes(n=5)
    with pytest.raises(ValueError, match="features"):
        pose_separation_mm(np.zeros((3, 2)), pos, clip, frame)
    with pytest.raises(ValueError, match="no cameras"):
        choose_view({}, pos, clip, frame)
