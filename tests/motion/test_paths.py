"""Transition paths (Sec. 4.2, P1-P4): end points, synthesis, acceptance, real data."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.distance import cdist
from scipy.spatial.transform import Rotation, Slerp

from hulltrack.motion.paths import (
    PathOptions,
    TransitionPath,
    _SlerpPath,
    find_end_points,
    pose_angles,
    pose_frame_positions,
    synthesize_path,
    theta2,
    transition_paths,
    world_path_joints,
)
from hulltrack.motion.procedural import procedural_motion
from hulltrack.motion.skeleton import BONES, N_JOINTS, Motion, forward_kinematics, remove_heading


@pytest.fixture(scope="module")
def clips():
    return {
        "walk": procedural_motion("walk", 90, seed=0),
        "walk2": procedural_motion("walk", 90, seed=11),   # the same walk, other seed noise
        "jog": procedural_motion("jog", 90, seed=0),
    }


def _theta2_reference(y: np.ndarray) -> np.ndarray:
    """theta'' of P1 written plainly: arccos of the normalized inner products."""
    y = y.reshape(len(y), -1)
    cos = np.sum(y[1:] * y[:-1], axis=1) / (np.linalg.norm(y[1:], axis=1)
                                            * np.linalg.norm(y[:-1], axis=1))
    th = np.arccos(np.clip(cos, -1, 1))
    return (th[2:] - th[1:-1]) - (th[1:-1] - th[:-2])


# ---------------------------------------------------------------------------- pose vectors
def test_pose_frame_positions_root_centred_and_heading_free(clips):
    m = clips["walk"]
    pos = pose_frame_positions(m)
    np.testing.assert_allclose(pos[:, 0], 0.0, atol=1e-12)
    # turning the whole clip about z (another heading) leaves the pose vectors unchanged
    turned = m.poses.copy()
    turned[:, :3] = (Rotation.from_euler("z", 1.1) * Rotation.from_rotvec(m.poses[:, :3])).as_rotvec()
    pos2 = pose_frame_positions(Motion(m.skeleton, turned, m.root, m.fps))
    np.testing.assert_allclose(pos2, pos, atol=1e-9)
    # and they face +x: the hips lie along y
    hips = pos[:, 1] - pos[:, 4]
    assert np.all(np.abs(hips[:, 1]) > 5 * np.abs(hips[:, 0]))


def test_pose_angles_and_theta2_known_answers():
    rng = np.random.default_rng(0)
    y = rng.normal(size=(20, 51))
    th = pose_angles(y)
    cos = np.sum(y[1:] * y[:-1], 1) / np.linalg.norm(y[1:], axis=1) / np.linalg.norm(y[:-1], axis=1)
    np.testing.assert_allclose(th, np.arccos(cos), atol=1e-12)
    np.testing.assert_allclose(theta2(y), _theta2_reference(y), atol=1e-10)
    # theta is the angular step, theta'' its second difference: a vector turning in a plane
    # through the angle a k^3 / 6 has steps a (3k^2 - 3k + 1) / 6, so theta''_k = a exactly
    k = np.arange(12)
    ang = 0.01 * k ** 3 / 6
    circ = np.zeros((12, 51))
    circ[:, 0], circ[:, 1] = 2 * np.cos(ang), 2 * np.sin(ang)
    np.testing.assert_allclose(theta2(circ), 0.01, atol=1e-10)


def test_slerp_path_is_scipy_slerp_per_joint(clips):
    a, b = clips["walk"].poses[10], clips["jog"].poses[40]
    u = np.linspace(0, 1, 7)
    path = _SlerpPath(a, b, clips["walk"].skeleton)
    got = Rotation.from_rotvec(path.poses(u).reshape(-1, 3)).as_quat().reshape(7, N_JOINTS, 4)
    for k in range(N_JOINTS):
        key = Rotation.from_rotvec(np.stack([a[3 * k:3 * k + 3], b[3 * k:3 * k + 3]]))
        want = Slerp([0, 1], key)(u).as_quat()
        dots = np.abs(np.sum(got[:, k] * want, axis=1))   # q and -q are one rotation
        np.testing.assert_allclose(dots, 1.0, atol=1e-12)


# ------------------------------------------------------------------------------ end points
def test_end_points_of_a_clip_and_its_shifted_copy(clips):
    m = clips["walk"]
    pos = pose_frame_positions(m)
    a, b = pos[:70], pos[15:]                 # b_j = a_{j+15}: exact matches on one diagonal
    pairs = find_end_points(a, b, threshold=1e-9, max_pairs=None)
    assert pairs, "the exact matches must be end points"
    assert all(i - j == 15 for i, j in pairs)
    # the diagonal is a ridge of equal similarity: suppression keeps them radius apart
    ii = sorted(i for i, _ in pairs)
    assert np.all(np.diff(ii) > 8)


def test_end_points_are_local_maxima_below_the_threshold(clips):
    pa = pose_frame_positions(clips["walk"])
    pb = pose_frame_positions(clips["jog"], clips["walk"].skeleton)
    ya, yb = pa.reshape(len(pa), -1), pb.reshape(len(pb), -1)
    dist = cdist(ya, yb)
    steps = np.concatenate([np.linalg.norm(np.diff(ya, axis=0), axis=1),
                            np.linalg.norm(np.diff(yb, axis=0), axis=1)])
    thr = 6 * np.median(steps)
    r = 8
    pairs = find_end_points(pa, pb, radius=r, max_pairs=None)
    assert pairs
    d = [dist[i, j] for i, j in pairs]
    assert d == sorted(d)                     # most similar first
    # the library computes its distances its own way: ties hold up to rounding
    eps = 1e-9 * dist.max()
    for i, j in pairs:
        assert dist[i, j] <= thr + eps
        assert 2 <= i < len(pa) - 2 and 2 <= j < len(pb) - 2
        # a maximum among the admissible pairs (2 frames from both clips' ends)
        win = dist[max(2, i - r):min(len(pa) - 2, i + r + 1),
                   max(2, j - r):min(len(pb) - 2, j + r + 1)]
        assert dist[i, j] <= win.min() + eps
    # one cycle pair gives one or a few pairs: at most ~3 per (walk cycle x jog cycle) cell
    cells = (len(pa) / 32.0) * (len(pb) / 21.0)
    assert len(pairs) <= 3 * cells
    assert find_end_points(pa, pb, max_pairs=3) == pairs[:3]
    # a stricter rule keeps a subset
    strict = find_end_points(pa, pb, threshold=(d[0] + d[1]) / 2, max_pairs=None)
    assert strict == pairs[:1]
    pct = find_end_points(pa, pb, rule="percentile", factor=1.0, max_pairs=None)
    assert pct and all(dist[i, j] <= np.percentile(dist, 1.0) + eps for i, j in pct)


def test_clips_from_one_rest_pose_get_an_end_point_beside_it():
    """Two clips that leave one rest pose (as mocap takes often do) are most alike at their
    first frames, which are too close to the ends to be end points; the best admissible
    pair, the first frames 2 from the ends, is one, and is not suppressed by them."""
    t = np.arange(30, dtype=np.float64)
    rest = np.zeros((17, 3))
    a = rest + (t ** 2)[:, None, None] * np.array([1e-3, 0.0, 0.0])   # (30, 17, 3)
    b = rest + (t ** 2)[:, None, None] * np.array([0.0, 1e-3, 0.0])
    dist = cdist(a.reshape(30, -1), b.reshape(30, -1))
    assert np.unravel_index(dist.argmin(), dist.shape) == (0, 0)     # the corner is best
    assert find_end_points(a, b, threshold=1.0, max_pairs=None) == [(2, 2)]


def _joined(*parts: Motion) -> Motion:
    m0 = parts[0]
    labels = [lab for m in parts for lab in m.labels] if all(m.labels for m in parts) else None
    return Motion(m0.skeleton, np.concatenate([m.poses for m in parts]),
                  np.concatenate([m.root for m in parts]), m0.fps, m0.name, labels)


def test_end_points_of_an_action_of_several_clips_are_those_of_each_clip(clips):
    """An action trained from two takes: its end points are each take's own, as if the takes
    were two actions' clips, at the frames of the joined motion; none sits at the jump
    between the takes or lets a pair of the other take suppress it."""
    w, jog = clips["walk"], clips["jog"]
    t1, t2 = w.slice(0, 40), clips["walk2"].slice(25, 75)
    joined = _joined(t1, t2)
    pos = lambda m: pose_frame_positions(m, w.skeleton)
    thr = 0.5
    got = find_end_points(pos(joined), pos(jog), threshold=thr, max_pairs=None,
                          clips_a=(40, 50))
    want = sorted([(i, j) for i, j in find_end_points(pos(t1), pos(jog), threshold=thr,
                                                      max_pairs=None)]
                  + [(i + 40, j) for i, j in find_end_points(pos(t2), pos(jog), threshold=thr,
                                                             max_pairs=None)])
    assert got and sorted(got) == want
    assert all(not (38 <= i < 42) for i, _ in got)    # 2 frames from either side of the jump
    with pytest.raises(ValueError, match="do not split"):
        find_end_points(pos(joined), pos(jog), clips_a=(40, 40))


def test_paths_of_an_action_of_several_clips_stay_inside_their_clips(clips):
    """A path to or from the second take is the path of that take alone, at the joined
    motion's frames: its P1 bounds (y_max, theta''_max) see no jump between the takes."""
    w, jog = clips["walk"], clips["jog"]
    t1, t2 = w.slice(0, 40), clips["walk2"].slice(25, 75)
    opts = PathOptions(threshold=0.5, max_pairs=None)
    joined = transition_paths(_joined(t1, t2), jog, opts, include_rejected=True,
                              clips_a=(40, 50))
    by_key = {(p.source, p.i0, p.j0): p for p in joined}
    alone = transition_paths(t2, jog, opts, include_rejected=True)
    assert alone and len(joined) > len(alone)
    walk_name = alone[0].source
    for p in alone:
        forward = p.source == walk_name  # take -> jog: the take's frames are i, i0
        di, dj = (40, 0) if forward else (0, 40)
        q = by_key[(p.source, p.i0 + di, p.j0 + dj)]
        assert (q.i, q.j) == (p.i + di, p.j + dj)
        assert q.n_synth == p.n_synth and q.accepted == p.accepted
        assert q.y_max == pytest.approx(p.y_max) and q.theta2_max == pytest.approx(p.theta2_max)
        np.testing.assert_allclose(q.poses, p.poses, atol=1e-12)


# ------------------------------------------------------------------------------- synthesis
def _check_path(p: TransitionPath, a: Motion, b: Motion) -> None:
    """Invariants of every path: its ends are the end frames, its junction theta''."""
    skel = a.skeleton
    pa, pb = pose_frame_positions(a, skel), pose_frame_positions(b, skel)
    assert len(p.poses) == len(p.positions) == p.n_synth + 2
    np.testing.assert_allclose(p.positions[0], pa[p.i], atol=1e-12)
    np.testing.assert_allclose(p.positions[-1], pb[p.j], atol=1e-12)
    ends = remove_heading(np.stack([a.poses[p.i], b.poses[p.j]]))
    np.testing.assert_allclose(forward_kinematics(skel, p.poses[[0, -1]]),
                               forward_kinematics(skel, ends), atol=1e-12)
    np.testing.assert_allclose(p.root_height[[0, -1]], [a.root[p.i, 2], b.root[p.j, 2]])
    ya, yb = pa.reshape(len(pa), -1), pb.reshape(len(pb), -1)
    junction = np.concatenate([ya[p.i - 2:p.i], p.positions.reshape(len(p.poses), -1),
                               yb[p.j + 1:p.j + 3]])
    np.testing.assert_allclose(p.theta2_path, _theta2_reference(junction), atol=1e-9)
    assert p.steps.max() <= p.y_max * (1 + 1e-6)
    if p.accepted:
        assert np.abs(p.theta2_path).max() <= p.theta2_max * (1 + 1e-9)
    assert p.i <= p.i0 and p.j >= p.j0 and p.i0 - p.i == p.j - p.j0 == p.shifts


def test_equal_spacing_steps_are_y_max(clips):
    """The paper's P2: every step equal, y_max rounded down to a whole number of steps."""
    a, b = clips["walk"], clips["walk2"]
    pairs = find_end_points(pose_frame_positions(a), pose_frame_positions(b, a.skeleton),
                            max_pairs=4)
    accepted = 0
    for i, j in pairs:
        p = synthesize_path(a, i, b, j, spacing="equal")
        _check_path(p, a, b)
        st = p.steps
        np.testing.assert_allclose(st, p.step, rtol=1e-3)
        n = len(st)                           # N_I + 1 steps
        assert p.step <= p.y_max * (1 + 1e-6)
        if p.n_synth > 1:                     # one step fewer would exceed y_max
            assert p.step * n / (n - 1) > p.y_max
        accepted += p.accepted
    assert accepted >= 1


def test_ramp_spacing_keeps_the_samples_pace(clips):
    a, b = clips["walk"], clips["jog"]
    pairs = find_end_points(pose_frame_positions(a), pose_frame_positions(b, a.skeleton),
                            max_pairs=3)
    pa, pb = pose_frame_positions(a), pose_frame_positions(b, a.skeleton)
    for i, j in pairs:
        for p, src, dst in ((synthesize_path(a, i, b, j), a, b),
                            (synthesize_path(b, j, a, i, skeleton=a.skeleton), b, a)):
            _check_path(p, src, dst)
            assert p.accepted
            st = p.steps
            if len(st) >= 3:                  # steps change at a constant rate
                np.testing.assert_allclose(np.diff(st), np.diff(st).mean(), atol=1e-3 * st.max())
            ys, yd = (pa, pb) if src is a else (pb, pa)
            pace_in = np.linalg.norm(ys[p.i] - ys[p.i - 1])
            pace_out = np.linalg.norm(yd[p.j + 1] - yd[p.j])
            # the ramp runs from the source's pace towards the target's
            assert np.sign(st[-1] - st[0]) == np.sign(pace_out - pace_in) or len(st) == 1


def test_rejected_paths_move_end_points_apart(clips):
    # the literal P2 on smooth clips: a walk junction against a jog's y_max fails theta''
    a, b = clips["walk"], clips["jog"]
    i, j = find_end_points(pose_frame_positions(a), pose_frame_positions(b, a.skeleton))[0]
    p = synthesize_path(a, i, b, j, spacing="equal", max_shift=3)
    _check_path(p, a, b)
    assert not p.accepted
    assert p.shifts == 3 and (p.i, p.j) == (i - 3, j + 3)
    assert np.abs(p.theta2_path).max() > p.theta2_max
    literal = PathOptions(spacing="equal", max_shift=3, max_pairs=1)
    kept = transition_paths(a, b, literal)
    assert not any(q.source == "walk" and (q.i0, q.j0) == (i, j) for q in kept)
    assert len(transition_paths(a, b, literal, include_rejected=True)) == 2


def test_transition_paths_both_directions(clips):
    a, b = clips["walk"], clips["jog"]
    paths = transition_paths(a, b, PathOptions(max_pairs=3))
    pairs = find_end_points(pose_frame_positions(a), pose_frame_positions(b, a.skeleton),
                            max_pairs=3)
    assert len(paths) == 2 * len(pairs)        # every ramp path of this pair is accepted
    for k, (i, j) in enumerate(pairs):
        fwd, back = paths[2 * k], paths[2 * k + 1]
        assert (fwd.source, fwd.target, fwd.i0, fwd.j0) == ("walk", "jog", i, j)
        assert (back.source, back.target, back.i0, back.j0) == ("jog", "walk", j, i)
        _check_path(fwd, a, b)
        _check_path(back, b, a)


def test_walk_jog_needs_more_frames_than_two_walks(clips):
    n_wj = [p.n_synth for p in transition_paths(clips["walk"], clips["jog"])]
    n_ww = [p.n_synth for p in transition_paths(clips["walk"], clips["walk2"])]
    assert n_wj and n_ww
    # typical counts (a few walk <-> walk paths are long after moving their end points apart)
    assert np.median(n_wj) > np.median(n_ww)
    assert np.mean(np.array(n_wj) >= 2) > np.mean(np.array(n_ww) >= 2)


def test_path_options_defaults_are_the_functions_defaults():
    """PathOptions() is transition_paths without options: the same defaults as the two
    functions it configures (a default changed in one place only fails here)."""
    import inspect

    opts = PathOptions()
    for fn, kwargs in ((find_end_points, opts.end_point_kwargs()),
                       (synthesize_path, opts.synthesis_kwargs())):
        params = inspect.signature(fn).parameters
        assert kwargs == {k: params[k].default for k in kwargs}, fn.__name__
    assert PathOptions.from_dict(opts.to_dict()) == opts
    assert PathOptions.from_dict({}) == opts


def test_world_path_joints_meet_the_end_frames_in_the_world(clips):
    """Rows 0 and K-1 are the end frames where they stand (heading and root put back); the
    rows in between keep the skeleton's bone lengths."""
    a = clips["walk"]
    b = Motion(clips["jog"].skeleton, remove_heading(clips["jog"].poses, yaw=-2.5),
               clips["jog"].root + [3.0, -1.0, 0.0], clips["jog"].fps, "jog")  # turned, moved
    for p in transition_paths(a, b, PathOptions(max_pairs=2)):
        src, dst = (a, b) if p.source == "walk" else (b, a)
        joints = world_path_joints(src, p.i, dst, p.j, p.poses, p.u)
        assert joints.shape == (len(p), N_JOINTS, 3)
        np.testing.assert_allclose(joints[0], src.positions()[p.i], atol=1e-9)
        # on the source's skeleton (the path's): the target's end pose at its world place
        end = forward_kinematics(src.skeleton, dst.poses[p.j], dst.root[p.j])
        np.testing.assert_allclose(joints[-1], end, atol=1e-9)
        parents, children = np.array(BONES).T
        np.testing.assert_allclose(
            np.linalg.norm(joints[:, children] - joints[:, parents], axis=-1),
            np.broadcast_to(src.skeleton.bone_lengths()[children], (len(p), len(children))),
            atol=1e-9)
        # the root moves along the straight line between the end roots
        s = p.u[:, None]
        np.testing.assert_allclose(joints[:, 0], (1 - s) * src.root[p.i] + s * dst.root[p.j]
                                   + src.skeleton.offsets[0], atol=1e-9)


def test_bad_input(clips):
    a, b = clips["walk"], clips["jog"]
    with pytest.raises(ValueError, match="end points .*need"):
        synthesize_path(a, 1, b, 10)
    with pytest.raises(ValueError, match="end points .*need"):
        synthesize_path(a, 10, b, len(b) - 2)
    with pytest.raises(ValueError, match="spacing"):
        synthesize_path(a, 10, b, 10, spacing="cubic")
    with pytest.raises(ValueError, match=r"\(T, 17, 3\)"):
        find_end_points(np.zeros((10, 51)), np.zeros((10, 17, 3)))
    with pytest.raises(ValueError, match="unknown rule"):
        find_end_points(pose_frame_positions(a), pose_frame_positions(b), rule="magic")
    with pytest.raises(ValueError, match="unknown rule"):
        PathOptions(rule="magic")


# ------------------------------------------------------------------------------- real data
@pytest.fixture(scope="module")
def cmu35(request):
    data = request.getfixturevalue("shared_data")
    mocap = pytest.importorskip("hulltrack.motion.mocap", reason="the mocap readers are not importable")
    d = data / "mocap" / "cmu" / "035"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        walk = mocap.load_mocap(d / "35_01.amc", asf=d / "35.asf", fps=30.0)
        clips = mocap.load_cmu35_walkjog(d / "cmu35WalkJog.mat", d / "35.asf")
    jog = next(m for name, m in clips.items() if m.labels and m.labels[0] == "jog")
    walk2 = clips["35_02"]
    return walk, walk2, jog


@pytest.mark.parametrize("spacing", ["ramp", "equal"])
def test_cmu35_walk_jog_needs_more_frames_than_walk_walk(cmu35, spacing):
    walk, walk2, jog = cmu35
    wj = transition_paths(walk, jog, PathOptions(spacing=spacing))
    ww = transition_paths(walk, walk2, PathOptions(spacing=spacing))
    assert wj and ww
    for p in wj[:4]:  # walk -> jog, then jog -> walk
        src, dst = (jog, walk) if p.source == "jog" else (walk, jog)
        _check_path(p, src, dst)
    n_wj, n_ww = [p.n_synth for p in wj], [p.n_synth for p in ww]
    assert np.median(n_wj) > np.median(n_ww)
    assert np.mean(np.array(n_wj) >= 2) > np.mean(np.array(n_ww) >= 2)
