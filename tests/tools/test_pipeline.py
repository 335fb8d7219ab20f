"""The CLI as one pipeline, end to end on a tiny synthetic studio (issue 7, section 3).

synth -> reconstruct -> describe -> train -> track -> evaluate through ``hulltrack`` itself,
then the cache behaviour: same settings reuse a result, other settings recompute.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from hulltrack.tools import rrlog
from hulltrack.tools.cli import main
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.io.hulls import load_hulls
from hulltrack.tools.io.track_file import load_track
from hulltrack.tools.pipeline import (
    ReconSettings,
    capture_volume,
    default_track_path,
    evaluate,
    hull_entry,
    reconstruct,
    track,
    unjoined_actions,
)
from hulltrack.tracker import TrackResult

SIZE = "200x150"


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    root = tmp_path_factory.mktemp("studio")
    for name, motion, frames, body, seed in (("walk", "walk", 40, "training", 0),
                                             ("jog", "jog", 40, "training", 1),
                                             ("test", "walk,jog", 30, "test", 2)):
        assert main(["synth", "--motion", motion, "--frames-per-action", str(frames),
                     "--out", str(root / name), "--size", SIZE, "--body", body,
                     "--seed", str(seed)]) == 0
    return root


def test_synth_writes_a_calibrated_capture_with_ground_truth(studio):
    cap = Capture.open(studio / "test")
    assert len(cap.cameras) == 8
    assert cap.n_frames == 60
    assert cap.motion() is not None and len(cap.motion()) == 60
    assert set(cap.labels) == {"walk", "jog"}
    img = cap.image(0, cap.camera_names[0])
    assert img.shape == (150, 200, 3)


def test_reconstruct_is_cached_by_settings(studio):
    cap = Capture.open(studio / "walk")
    a = reconstruct(cap, ReconSettings(), progress=False)
    folder = hull_entry(cap, ReconSettings()).folder
    stamp = (folder / "hulls.npz").stat().st_mtime_ns
    b = reconstruct(cap, ReconSettings(), progress=False)
    assert (folder / "hulls.npz").stat().st_mtime_ns == stamp  # reused, not recomputed
    assert all(np.array_equal(x, y) for x, y in zip(a.body, b.body))
    coarse = reconstruct(cap, ReconSettings(voxel=0.03), progress=False)
    assert coarse.voxel == 0.03 and coarse.shape != a.shape
    # the same body, carved 8x coarser: about 1/8 as many voxels (hull excess grows a little)
    ratio = np.median([len(c) / len(f) for c, f in zip(coarse.body, a.body)])
    assert 0.08 < ratio < 0.3
    hs = load_hulls(folder / "hulls.npz")
    assert len(hs) == cap.n_frames
    # every occupied voxel centre lies in the carving volume
    lo, hi = np.array(capture_volume(cap, ReconSettings()))
    pts = hs.body_points(0)
    assert len(pts) and (pts >= lo).all() and (pts <= hi).all()


def test_train_track_evaluate_through_the_cli(studio, tmp_path, capsys):
    bank = tmp_path / "bank"
    rrd = tmp_path / "bank.rrd"
    assert main(["train", "--action", f"walk={studio / 'walk'}", "--action",
                 f"jog={studio / 'jog'}", "--out", str(bank), "--iters", "40",
                 "--rrd", str(rrd)]) == 0
    manifest = json.loads((bank / "manifest.json").read_text())
    assert manifest["actions"] == ["walk", "jog"]
    # the recording: each model's latents and path samples, the interpolated path voxels
    summary = rrlog.summarize_rrd(rrd)
    for action in ("walk", "jog"):
        assert summary[f"/models/{action}/latent"]["LineStrips3D"] == 1
    assert summary["/models/jog/paths"]["Points3D"] == 1  # model 2 holds the paths (L2)
    path_frames = sum(v.get("Points3D", 0) for k, v in summary.items() if k.startswith("/paths/"))
    assert path_frames == sum(p["n_synth"] + 2 for p in manifest["paths"])
    track_file = tmp_path / "m5.npz"
    assert main(["track", str(studio / "test"), "--bank", str(bank), "--method", "M5",
                 "--particles", "200", "--out", str(track_file)]) == 0
    capsys.readouterr()
    assert main(["evaluate", str(track_file), "--json"]) == 0
    out = capsys.readouterr()
    report = json.loads(out.out)  # stdout is exactly one JSON object; the summary is stderr's
    assert "RMS joint error" in out.err
    assert report["frames"] == 60
    assert np.isfinite(report["rms_mm"]) and report["rms_mm"] > 0
    # a test subject with other proportions: loose bounds, the experiment measures it properly
    assert report["rms_mm"] < 150
    assert report["selection_accuracy"] is not None
    # --budget: where the error comes from, over the same frames (here all: every frame has
    # evidence and a model), from the bank the sidecar names
    assert main(["evaluate", str(track_file), "--json", "--budget"]) == 0
    out = capsys.readouterr()
    budget = json.loads(out.out)["budget"]
    assert "error budget over 60 frames" in out.err
    assert budget["frames"] == 60 and len(budget["per_frame_mm"]["model_floor"]) == 60
    assert budget["rms_mm"]["track"] == pytest.approx(report["rms_mm"])
    # the model floor starts at the bank's nearest sample, so it is at most the nearest
    # training pose (up to the pose GP's reconstruction of its own frames)
    assert budget["rms_mm"]["model_floor"] <= budget["rms_mm"]["nearest_training_pose"] + 2.0
    assert 0.0 <= budget["naming_away"]["feature_optimum"] <= 1.0
    # --rrd: the budget frame by frame, plots only; without --budget there is nothing to record
    budget_rrd = tmp_path / "budget.rrd"
    assert main(["evaluate", str(track_file), "--budget", "--rrd", str(budget_rrd), "-q"]) == 0
    capsys.readouterr()
    summary = rrlog.summarize_rrd(budget_rrd)
    for figure in ("nearest_training_pose", "model_floor", "feature_optimum", "track"):
        assert summary[f"/metrics/budget_mm/{figure}"]["Scalars"] == 60
    assert "StateChange" in summary["/selection/truth"]
    views = {(v["kind"], v["origin"]) for v in rrlog.summarize_blueprint(budget_rrd)}
    assert ("TimeSeries", "metrics/budget_mm") in views and not any(k == "3D" for k, _ in views)
    assert main(["evaluate", str(track_file), "--rrd", str(tmp_path / "no.rrd")]) == 2
    assert "--budget" in capsys.readouterr().err and not (tmp_path / "no.rrd").exists()
    # a sidecar whose bank is gone: one line naming it, nothing else reported
    moved = tmp_path / "moved.npz"
    shutil.copy(track_file, moved)
    meta = json.loads(track_file.with_suffix(".json").read_text())
    moved.with_suffix(".json").write_text(json.dumps(meta | {"bank": str(tmp_path / "gone")}))
    assert main(["evaluate", str(moved), "--budget"]) == 2
    out = capsys.readouterr()
    assert out.out == "" and len(out.err.strip().splitlines()) == 1 and "gone" in out.err
    # --oracle: the particles held in each frame's labelled action's model, in a folder and
    # sidecar of its own
    assert main(["track", str(studio / "test"), "--bank", str(bank), "--particles", "200",
                 "--oracle", "-q"]) == 0
    oracle_file = Path(capsys.readouterr().out.strip())
    assert json.loads(oracle_file.with_suffix(".json").read_text())["oracle"] is True
    assert "oracle" not in json.loads(track_file.with_suffix(".json").read_text())
    labels = np.array(Capture.open(studio / "test").motion().labels)
    held = load_track(oracle_file)
    assert np.array_equal(np.array(manifest["actions"])[held.selected], labels)
    assert oracle_file != default_track_path(studio / "test", bank, "M5", 200, 0)
    # M1 needs a unified bank: a clear error, exit code 2
    assert main(["track", str(studio / "test"), "--bank", str(bank), "--method", "M1"]) == 2
    assert "unified" in capsys.readouterr().err
    # track uses the bank's reconstruction settings: others are refused in one line, not ignored
    assert main(["track", str(studio / "test"), "--bank", str(bank), "--voxel", "0.03",
                 "--tolerance", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "voxel 0.015" in err and "voxel 0.03" in err
    assert "tolerance" not in err  # the one that agrees is not named
    # Python users get the result: the same track as the CLI's, and its evaluation
    result = track(studio / "test", bank, method="M5", particles=200, progress=False)
    assert isinstance(result, TrackResult)
    np.testing.assert_array_equal(result.poses, load_track(track_file).poses)
    assert evaluate(result, studio / "test")["rms_mm"] == report["rms_mm"]


def test_bad_capture_path_is_a_clear_error(tmp_path, capsys):
    assert main(["reconstruct", str(tmp_path / "nothing")]) == 2
    assert "nothing" in capsys.readouterr().err


def test_train_add_trains_only_the_new_action(studio, tmp_path):
    bank = tmp_path / "bank"
    assert main(["train", "--action", f"walk={studio / 'walk'}", "--out", str(bank),
                 "--iters", "20"]) == 0
    before = {p.name: p.read_bytes() for p in bank.iterdir() if p.name != "manifest.json"}
    assert main(["train", "--add", "--action", f"jog={studio / 'jog'}", "--out", str(bank),
                 "--iters", "20"]) == 0
    manifest = json.loads((bank / "manifest.json").read_text())
    assert manifest["actions"] == ["walk", "jog"]
    for name, data in before.items():  # the walk model's files are untouched
        assert (bank / name).read_bytes() == data
    assert len(list(bank.iterdir())) > len(before) + 1
    # adding an action the bank has is an error
    assert main(["train", "--add", "--action", f"jog={studio / 'jog'}", "--out", str(bank)]) == 2


def test_the_bank_records_its_subjects_and_track_warns_of_another_size(studio, tmp_path,
                                                                        monkeypatch, caplog):
    """A bank keeps each training capture's subject scale; tracking a capture whose subject
    height lies far outside the training subjects' says so (the features are in its units)."""
    import logging

    from hulltrack.tools import pipeline
    from hulltrack.tools.io.bank_file import load_bank
    from hulltrack.tools.stages import hull_scale

    bank_dir = tmp_path / "bank"
    assert main(["train", "--action", f"walk={studio / 'walk'}", "--action",
                 f"jog={studio / 'jog'}", "--out", str(bank_dir), "--iters", "5"]) == 0
    bank = load_bank(bank_dir)
    scales = bank.settings["subject_scales"]
    assert set(scales) == {str((studio / a).resolve()) for a in ("walk", "jog")}
    walk_hulls = reconstruct(Capture.open(studio / "walk"))
    np.testing.assert_allclose(scales[str((studio / "walk").resolve())],
                               hull_scale(walk_hulls, "stature"))
    # the demo's test subject (1.62 m against 1.75 m) is within the range
    test_scale = hull_scale(reconstruct(Capture.open(studio / "test")), "stature")
    assert pipeline.subject_size_warning(bank, test_scale, "test") is None
    # a bank of giants: the same capture is far below them
    bank.settings["subject_scales"] = {k: [1.6 * v[0], v[1], v[2]] for k, v in scales.items()}
    msg = pipeline.subject_size_warning(bank, test_scale, "test")
    assert msg.startswith("test: the subject's height in this capture is ")
    # and track logs it, once, for a range the capture falls outside of
    monkeypatch.setattr(pipeline, "SIZE_RANGE", (1.3, 2.0))
    with caplog.at_level(logging.WARNING, logger="hulltrack"):
        track(studio / "test", bank_dir, particles=20, out=None, progress=False)
    assert sum("the subject's height in this capture" in r.message for r in caplog.records) == 1


def test_a_training_capture_of_another_height_is_named():
    from hulltrack.tools.pipeline import odd_training_sizes

    scales = {"/c/twist": [1.80, 0.15, 6000.0], "/c/jog": [1.81, 0.15, 6000.0],
              "/c/kneeraise": [1.79, 0.15, 6000.0], "/c/toetouch": [1.32, 0.23, 6000.0]}
    msgs = odd_training_sizes(scales)
    assert len(msgs) == 1 and msgs[0].startswith("/c/toetouch: the subject's height in this "
                                                 "training capture is 1.32 m")
    assert odd_training_sizes({k: v for k, v in scales.items() if k != "/c/toetouch"}) == []


def test_describe_says_the_units_of_its_features(studio, capsys):
    """``hulltrack describe`` names the subject scale the volume features are in units of."""
    from hulltrack.tools.stages import hull_scale

    assert main(["describe", str(studio / "walk")]) == 0
    err = capsys.readouterr().err
    h, r, _ = hull_scale(reconstruct(Capture.open(studio / "walk")), "stature")
    assert f"in units of the subject (stature): height {h:.3f} m, radius {r:.3f} m" in err
    assert main(["describe", str(studio / "walk"), "--volume-norm", "metric"]) == 0
    assert "in units of the subject" not in capsys.readouterr().err


def test_features_keep_their_subject_scale_through_the_cache(studio):
    """The scale is computed once with the features and read back with them."""
    from hulltrack.tools.pipeline import describe
    from hulltrack.tools.stages import hull_scale

    cap = Capture.open(studio / "jog")
    first, hulls = describe(cap, progress=False, force=True)
    again, _ = describe(cap, progress=False)  # from the cache
    np.testing.assert_array_equal(first.scale, hull_scale(hulls, "stature"))
    np.testing.assert_array_equal(again.scale, first.scale)
    np.testing.assert_array_equal(again.values, first.values)
    assert describe(cap, progress=False, volume_norm="metric")[0].scale is None


def test_the_oracle_holds_labels_that_name_the_banks_models():
    from types import SimpleNamespace

    from hulltrack.tools.io.errors import UserError
    from hulltrack.tools.pipeline import _oracle_models

    bank = SimpleNamespace(kind="independent",
                           models=[SimpleNamespace(name="walk"), SimpleNamespace(name="jog")])
    cap = SimpleNamespace(root=Path("caps/x"), labels=["wave"] * 3, n_frames=3,
                          motion=lambda: None)
    with pytest.raises(UserError, match=r"caps/x: .*no label \(wave\) names a model of the "
                                        r"bank \(walk, jog\)"):
        _oracle_models(cap, bank)
    assert _oracle_models(cap, bank, ["jog", "wave", "walk"]).tolist() == [1, -1, 0]
    with pytest.raises(ValueError, match="2 oracle labels for 3 frames"):
        _oracle_models(cap, bank, ["jog", "walk"])
    with pytest.raises(UserError, match="needs an independent bank"):
        _oracle_models(cap, SimpleNamespace(kind="unified", models=bank.models))


def test_a_shape_context_bank_learns_the_view_that_tells_its_poses_apart(studio, tmp_path):
    from hulltrack.tools.io.bank_file import load_bank
    from hulltrack.tools.view_choice import MARGIN

    actions = ["--action", f"walk={studio / 'walk'}", "--action", f"jog={studio / 'jog'}"]
    bank = tmp_path / "sc"
    assert main(["train", *actions, "--out", str(bank), "--feature", "shape-context",
                 "--iters", "5", "-q"]) == 0
    settings = load_bank(bank).settings
    scores = settings["camera_scores"]
    # every camera of the captures was scored on the training frames, and the lowest won
    assert list(scores) == Capture.open(studio / "walk").camera_names
    assert all(np.isfinite(v) and v > 0 for v in scores.values())
    best = min(scores, key=scores.get)
    first = next(iter(scores))
    clearly = scores[best] < (1 - MARGIN) * scores[first]
    assert settings["camera"] == (best if clearly else first)
    # the paper's literal choice: one camera named by hand, nothing scored
    fixed = tmp_path / "sc_cam3"
    assert main(["train", *actions, "--out", str(fixed), "--feature", "shape-context",
                 "--iters", "5", "--camera", "cam3", "-q"]) == 0
    settings = load_bank(fixed).settings
    assert settings["camera"] == "cam3" and "camera_scores" not in settings
    # --add keeps the bank's view
    assert main(["train", "--add", "--action", f"jog2={studio / 'jog'}", "--out", str(fixed),
                 "--feature", "shape-context", "--iters", "5", "--camera", "cam1", "-q"]) == 2


def test_a_bank_with_a_pose_block_trains_tracks_and_keeps_it_on_add(studio, tmp_path):
    """``train --pose-weight``: the models learn the volume descriptor and the pose block, the
    bank file keeps the block, tracking reads it, and ``--add`` keeps it (another weight is a
    one-line input error)."""
    from hulltrack.tools.io.bank_file import load_bank

    bank = tmp_path / "posed"
    assert main(["train", "--action", f"walk={studio / 'walk'}", "--action",
                 f"jog={studio / 'jog'}", "--out", str(bank), "--iters", "5",
                 "--pose-weight", "1", "-q"]) == 0
    loaded = load_bank(bank)
    norm = loaded.normalizer
    assert norm.pose_weight == 1.0 and norm.pose_map.shape == (1152, 51)
    assert {m.gpdm.feature_dim for m in loaded.models} == {1152 + 51}
    track = tmp_path / "t.npz"
    assert main(["track", str(studio / "test"), "--bank", str(bank), "--particles", "50",
                 "--out", str(track), "-q"]) == 0
    assert np.all(np.isfinite(load_track(track).poses))
    assert main(["train", "--add", "--action", f"jog2={studio / 'jog'}", "--out", str(bank),
                 "--iters", "5", "--pose-weight", "0.5", "-q"]) == 2
    assert main(["train", "--add", "--action", f"jog2={studio / 'jog'}", "--out", str(bank),
                 "--iters", "5", "-q"]) == 0
    grown = load_bank(bank)
    np.testing.assert_array_equal(grown.normalizer.pose_map, norm.pose_map)
    assert grown.models[-1].gpdm.feature_dim == 1152 + 51


def test_train_names_the_actions_no_transition_path_joins():
    import dataclasses

    from hulltrack.motion.bank import build_bank
    from tests.motion.tiny_banks import CONFIG, make_actions, path_features

    bank = build_bank(make_actions(), "independent", path_feature_fn=path_features,
                      gpdm_config=CONFIG)
    assert unjoined_actions(bank) is None  # the gaits' paths join them all
    first = [p for p in bank.portals if {p.model, p.target_model} == {0, 1}]
    cut = dataclasses.replace(bank, portals=first)  # model 2 reachable from no other
    msg = unjoined_actions(cut)
    assert msg is not None and "M4 cannot switch" in msg
    assert f"({bank.actions[0]}, {bank.actions[1]} | {bank.actions[2]})" in msg
    assert unjoined_actions(dataclasses.replace(cut, kind="unified")) is None
