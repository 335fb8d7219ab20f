"""Tracking without ground truth and the world motion of a track (issue 12 §4), end to end on a
tiny synthetic studio: a capture whose mocap is removed tracks, records (no error curves) and
exports; evaluate says in one line that there is no truth; the world root of a track follows
the subject's true pelvis."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from hulltrack.tools.cli import main
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.track_file import load_track, load_world
from hulltrack.tools.pipeline import reconstruct
from hulltrack.tools.world_motion import hull_height, root_trajectory, subject_skeleton

SIZE = "160x120"


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    root = tmp_path_factory.mktemp("world")
    for name, frames, body, seed in (("walk", 30, "training", 0), ("test", 16, "test", 2)):
        assert main(["synth", "--motion", "walk", "--frames-per-action", str(frames),
                     "--out", str(root / name), "--size", SIZE, "--cameras", "6",
                     "--body", body, "--seed", str(seed)]) == 0
    shutil.copytree(root / "test", root / "nomocap")
    shutil.rmtree(root / "nomocap" / "mocap")
    shutil.rmtree(root / "nomocap" / "truth")
    assert main(["train", "--action", f"walk={root / 'walk'}", "--out", str(root / "bank"),
                 "--iters", "15"]) == 0
    return root


def test_root_trajectory_follows_the_true_pelvis(studio):
    cap = Capture.open(studio / "test")
    truth = cap.motion()
    hulls = reconstruct(cap, progress=False)
    root = root_trajectory(hulls, truth.poses, truth.skeleton)
    # the hull's centroid is the body's, a few cm from the pelvis; the height is the pose's
    assert np.abs(root[:, :2] - truth.root[:, :2]).max() < 0.08
    assert np.abs(root[:, 2] - truth.root[:, 2]).max() < 0.06
    skel, source = subject_skeleton(None, hulls)
    assert source == "hull height"
    # a body of the hull's height: within 10% of the subject's own skeleton
    assert skel.height() == pytest.approx(truth.skeleton.height(), rel=0.1)
    assert hull_height(hulls) > truth.skeleton.height()  # the head's top is above its joint


def test_track_rrd_export_without_mocap(studio, tmp_path, capsys):
    out, rrd = tmp_path / "t.npz", tmp_path / "t.rrd"
    assert main(["track", str(studio / "nomocap"), "--bank", str(studio / "bank"),
                 "--method", "M3", "--particles", "40", "--out", str(out),
                 "--rrd", str(rrd)]) == 0
    assert rrd.stat().st_size > 0
    result, world = load_track(out), load_world(out)
    assert world is not None and len(world.root) == result.n_frames == 16
    assert world.skeleton_source == "hull height" and world.fps == 30.0
    np.testing.assert_array_equal(world.heading, 0.0)
    capsys.readouterr()
    assert main(["evaluate", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no mocap ground truth" in err[0]
    bvh = tmp_path / "t.bvh"
    assert main(["export", str(out), "--out", str(bvh)]) == 0
    assert "Frame Time: 0.03333333" in bvh.read_text()


def test_track_with_mocap_keeps_the_mocap_skeleton_and_an_old_track_refuses_export(
        studio, tmp_path, capsys):
    out = tmp_path / "t.npz"
    assert main(["track", str(studio / "test"), "--bank", str(studio / "bank"),
                 "--method", "M3", "--particles", "40", "--out", str(out)]) == 0
    world = load_world(out)
    truth = Capture.open(studio / "test").motion()
    assert world.skeleton_source == "mocap"
    np.testing.assert_allclose(world.skeleton.offsets, truth.skeleton.offsets)
    # a version-1 track (no world entries) still loads, and export says what is missing
    from hulltrack.tools.io.track_file import save_track
    save_track(load_track(out), tmp_path / "old.npz")
    assert load_world(tmp_path / "old.npz") is None
    capsys.readouterr()
    assert main(["export", str(tmp_path / "old.npz"), "--out", str(tmp_path / "o.csv")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "version-1 track" in err[0] and "world motion" in err[0]
    assert f"hulltrack track CAPTURE --bank BANK --out {tmp_path / 'old.npz'}" in err[0]


def test_export_of_a_version_1_track_says_the_command_that_makes_it_again(
        studio, tmp_path, capsys):
    import shlex
    import shutil

    from hulltrack.tools.io.track_file import save_track

    made = tmp_path / "t.npz"
    assert main(["track", str(studio / "test"), "--bank", str(studio / "bank"),
                 "--method", "M3", "--particles", "40", "--seed", "3", "--out", str(made)]) == 0
    old = tmp_path / "old" / "t.npz"
    old.parent.mkdir()
    save_track(load_track(made), old)  # no world entries: version 1
    shutil.copy(made.with_suffix(".json"), old.with_suffix(".json"))
    capsys.readouterr()
    assert main(["export", str(old), "--out", str(tmp_path / "o.csv")]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    command = line.split("make it again: ", 1)[1]
    words = shlex.split(command)
    assert words[:2] == ["hulltrack", "track"] and words[-2:] == ["--out", str(old)]
    assert main(words[1:]) == 0  # the command it gives does make it again
    assert load_world(old) is not None
    np.testing.assert_array_equal(load_track(old).poses, load_track(made).poses)
    assert main(["export", str(old), "--out", str(tmp_path / "o.csv")]) == 0
