"""The demo end to end at a reduced image size: the paper's claim on the procedural studio.

Training subject walk and jog, test subject (other proportions) walk -> jog -> walk, real
hulls and volume descriptors, all five methods, at 320x240. The bounds below leave room for
platform noise but fail if tracking through the change of action breaks.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from hulltrack.tools import rrlog
from hulltrack.tools.demo import run_demo
from hulltrack.tools.pipeline import evaluate

# the whole demo pipeline (render, carve, train three banks, track five methods): minutes
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    rrd = out / "demo.rrd"
    summary = run_demo(out=out, rrd=rrd, size=(320, 240), progress=False)
    return out, rrd, summary


def test_m5_follows_the_change_of_action(demo):
    out = demo[0]
    m5 = evaluate(out / "tracks" / "M5.npz")
    assert m5["frames"] == 180
    assert m5["selection_accuracy_away"] >= 0.9
    assert m5["rms_mm"] < 60
    assert set(m5["per_action_rms_mm"]) == {"walk", "jog"}
    assert json.loads((out / "results.json").read_text())["methods"]["M5"]["rms_mm"] == \
        pytest.approx(m5["rms_mm"])


def test_the_demo_says_where_m5s_error_comes_from(demo):
    """M5's error budget (``tracker.budget.track_budget``) over the test's frames: its track
    figure is M5's RMS, the model floor is at most the nearest training pose (it starts at
    the bank's nearest sample), and results.json keeps it."""
    out, _, summary = demo
    b = summary["M5_budget"]
    rms = b["rms_mm"]
    assert b["frames"] == 180
    assert rms["track"] == pytest.approx(summary["methods"]["M5"]["rms_mm"])
    assert rms["model_floor"] <= rms["nearest_training_pose"] + 2.0
    assert b["steps_mm"]["features"] == pytest.approx(rms["feature_optimum"] - rms["model_floor"])
    assert b["naming_away"]["track"] == pytest.approx(
        summary["methods"]["M5"]["selection_accuracy_away"])
    assert json.loads((out / "results.json").read_text())["M5_budget"]["rms_mm"] == \
        pytest.approx(rms)


def test_every_method_tracks_without_nan(demo):
    out, _, summary = demo
    for method in ("M1", "M2", "M3", "M4", "M5"):
        r = evaluate(out / "tracks" / f"{method}.npz")
        assert np.all(np.isfinite(r["per_frame_mm"]))
        assert summary["methods"][method]["rms_mm"] == pytest.approx(r["rms_mm"])


def test_demo_recording_holds_what_the_blueprint_shows(demo):
    _, rrd, _ = demo
    s = rrlog.summarize_rrd(rrd)
    for action in ("walk", "jog"):
        assert s[f"/models/{action}/particles"]["Points3D"] == 180
        assert s[f"/models/{action}/latent"]["LineStrips3D"] == 1
    for method in ("M1", "M2", "M3", "M4", "M5"):
        assert s[f"/metrics/error_mm/{method}"]["Scalars"] == 180
    every = rrlog.RecordingOptions().images_every  # the solid hull with the images
    assert s["/world/hull/solid"]["Boxes3D"] == len(range(0, 180, every))
    assert s["/world/hull/surface"]["Points3D"] == 180
    assert s["/features/volume/counts"]["Tensor"] == 180
    assert s["/selection/log"]["TextLog"] == 180
    assert s["/world/skeleton/estimate"]["Points3D"] == 180
    assert sum(1 for k, v in s.items() if v.get("Pinhole")) == 8


def test_demo_ends_with_its_pictures(demo):
    out = demo[0]
    for name in ("demo.png", "still.png"):
        assert (out / name).stat().st_size > 10_000
