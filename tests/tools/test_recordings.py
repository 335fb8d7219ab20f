"""A track recording read back (issue 14): what a reader of the .rrd sees per frame, with and
without ground truth, and the views of its blueprint."""

from __future__ import annotations

import shutil
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
import torch

from hulltrack.motion.procedural import procedural_sequence
from hulltrack.recon.camera import ring_rig
from hulltrack.tools import rrlog
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.pipeline import ReconSettings, reconstruct
from hulltrack.tools.recordings import log_track
from hulltrack.tools.studio.synth import synthesize_capture
from hulltrack.tools.subjects import body_params
from hulltrack.tracker import TrackResult

T = 32
MODELS = ("walk", "jog")


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    """A 4-camera walk -> jog capture, its hulls, a bank-like object and a track of it."""
    root = tmp_path_factory.mktemp("rec")
    motion = procedural_sequence([("walk", 16), ("jog", 16)], fps=30.0,
                                 body=body_params("test"), seed=2)
    synthesize_capture(motion, root / "cap", cameras=ring_rig(4, size=(160, 120)),
                       size=(160, 120), progress=False)
    cap = Capture.open(root / "cap")
    hulls = reconstruct(cap, ReconSettings(), progress=False)
    rng = np.random.default_rng(0)
    models = []
    for name in MODELS:  # what log_models reads of a trained model
        X = rng.normal(size=(20, 3))
        gpdm = SimpleNamespace(X=torch.as_tensor(X), seq_lengths=[20],
                               variance=lambda x: torch.ones(len(x)))
        models.append(SimpleNamespace(name=name, gpdm=gpdm,
                                      sample_is_synthetic=np.zeros(20, bool)))
    bank = SimpleNamespace(models=models, actions=list(MODELS))
    selected = np.array([0] * 18 + [1] * (T - 18))  # switches two frames after the truth
    P = 40
    result = TrackResult(
        method="M5", seed=0, model_names=list(MODELS), actions=list(MODELS),
        poses=cap.motion().poses + rng.normal(scale=0.02, size=cap.motion().poses.shape),
        latent_mean=np.zeros((T, 3)), selected=selected,
        selected_action=[MODELS[k] for k in selected], counts=np.full((T, 2), P // 2),
        log_scores=np.zeros((T, 2)), score_share=np.full((T, 2), 0.5),
        respread=np.zeros(T, bool), observed=np.ones(T, bool),
        switched=np.r_[False, np.diff(selected) != 0],
        particles=rng.normal(size=(T, P, 3)).astype(np.float32),
        particle_model=np.tile(np.repeat(np.arange(2), P // 2), (T, 1)).astype(np.int16),
        particle_logc=rng.normal(size=(T, P)).astype(np.float32))
    features = rng.random((T, 1152))
    return root, cap, hulls, bank, result, features


def _record(studio, tmp_path, cap=None, every=4):
    _, cap0, hulls, bank, result, features = studio
    rrd = tmp_path / "track.rrd"
    with rrlog.options(images_every=every):
        log_track(cap or cap0, bank, result, hulls, rrd, progress=False, features=features)
    return rrd


def test_track_recording_holds_every_per_frame_entity(studio, tmp_path):
    cap = studio[1]
    rrd = _record(studio, tmp_path)
    s = rrlog.summarize_rrd(rrd)
    names = cap.camera_names
    for n in names:  # images and silhouettes on every 4th frame: 0, 4, ..., 28
        assert s[f"/world/cameras/{n}/image"]["EncodedImage"] == T // 4
        assert s[f"/world/cameras/{n}/silhouette"]["SegmentationImage"] == T // 4
        assert s[f"/world/cameras/{n}"]["Pinhole"] == 1
    assert s["/world/hull/surface"]["Points3D"] == T
    assert s["/world/hull/solid"]["Boxes3D"] == T // 4  # with the images
    assert s["/features/volume/counts"]["Tensor"] == T
    assert s["/features/volume/distances"]["Tensor"] == T
    for m in MODELS:
        assert s[f"/models/{m}/particles"]["Points3D"] == T
    for which in ("truth", "estimate"):
        assert s[f"/world/skeleton/{which}"]["Points3D"] == T
    # the annotation context (joint names, bones) once, static; no 2D copies of skeletons
    assert s["/world/skeleton"] == {"static": 1, "temporal": 0, "AnnotationContext": 1}
    assert not any("/joints" in e or "bones" in e for e in s)
    # the selection as named states: one change of model, one of the true action
    assert s["/selection/action"]["StateChange"] == 2
    assert s["/selection/truth"]["StateChange"] == 2
    assert s["/selection/action"]["StateConfiguration"] == 1
    assert s["/selection/log"]["TextLog"] == T
    assert s["/metrics/error_mm/M5"]["Scalars"] == T
    assert not any("selected_model" in e for e in s)  # no index sharing the mm axis
    assert s["/description"] == {"static": 1, "temporal": 0, "TextDocument": 1}
    assert {"frame", "time"} <= rrlog.timelines(rrd)


def test_skeleton_points_carry_keypoint_ids_and_their_class(studio, tmp_path):
    from rerun.chunk import RrdReader

    rrd = _record(studio, tmp_path, every=0)
    seen = {}
    for chunk in RrdReader(str(rrd)).stream():
        if str(chunk.entity_path).startswith("/world/skeleton/"):
            b = chunk.to_record_batch()
            seen[str(chunk.entity_path)] = (b.column("Points3D:keypoint_ids").to_pylist()[0],
                                            b.column("Points3D:class_ids").to_pylist()[0])
    assert seen["/world/skeleton/truth"] == (list(range(17)), [rrlog.SKELETON_CLASSES["truth"]])
    assert seen["/world/skeleton/estimate"][1] == [rrlog.SKELETON_CLASSES["estimate"]]
    s = rrlog.summarize_rrd(rrd)
    assert not any(e.endswith("/image") for e in s)  # --rrd-images 0: no images at all


def test_blueprint_shows_cameras_with_3d_projected_and_hides_the_solid_hull(studio, tmp_path):
    _, cap, *_ = studio
    views = rrlog.summarize_blueprint(_record(studio, tmp_path))
    kinds = [v["kind"] for v in views]
    for kind in ("3D", "TimeSeries", "StateTimeline", "TextLog", "TextDocument", "Tensor"):
        assert kind in kinds, kind
    cams = [v for v in views if v["kind"] == "2D"]
    assert sorted(v["origin"] for v in cams) == sorted(f"world/cameras/{n}"
                                                        for n in cap.camera_names)
    for v in cams:  # the 3D skeletons and hull surface drawn through the pinhole
        assert "/world/skeleton/**" in v["contents"] and "/world/hull/surface" in v["contents"]
    assert {v["origin"] for v in views if v["kind"] == "3D"} == {"world"} | {
        f"models/{m}" for m in MODELS}
    from rerun.chunk import RrdReader

    reader = RrdReader(str(_record(studio, tmp_path)))
    hidden = [str(c.entity_path) for st in reader.blueprints() for c in reader.stream(store=st)
              if "EntityBehavior:visible" in c.to_record_batch().schema.names]
    assert len(hidden) == 1 and "/world/hull/solid" in hidden[0]


def test_a_capture_without_mocap_records_without_errors(studio, tmp_path):
    root = studio[0]
    bare = tmp_path / "bare"
    shutil.copytree(root / "cap", bare, ignore=shutil.ignore_patterns("derived"))
    (bare / "mocap" / "motion.npz").unlink()
    rrd = _record(studio, tmp_path, cap=Capture.open(bare))
    s = rrlog.summarize_rrd(rrd)
    assert not any(e.startswith("/metrics/error_mm") for e in s)
    assert "/world/skeleton/truth" not in s
    assert s["/world/skeleton/estimate"]["Points3D"] == T
    assert s["/selection/action"]["StateChange"] == 2


def test_still_frame_of_a_track_is_the_camera_image_with_hull_and_skeletons(studio, tmp_path):
    from hulltrack.tools.pictures import still_frame_of_track

    _, cap, hulls, _, result, _ = studio
    name = cap.camera_names[1]
    out = still_frame_of_track(cap, hulls, result, 20, name, tmp_path / "still.png")
    img = cv2.imread(str(out))
    assert img.shape == cap.image(20, name).shape
