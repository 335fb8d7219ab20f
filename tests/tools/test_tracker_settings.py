"""``hulltrack track --tracker KEY=VALUE``: TrackerConfig fields from the command line, typed,
validated before any work, recorded in the sidecar, and given their own default track folder."""

from __future__ import annotations

import argparse

import pytest

from hulltrack.tools import pipeline
from hulltrack.tools.cli import build_parser, tracker_setting
from hulltrack.tools.io.errors import UserError
from hulltrack.tracker import TrackerConfig


@pytest.mark.parametrize("text, key, value", [
    ("sharpness=1", "sharpness", 1.0), ("refine_steps=5", "refine_steps", 5),
    ("model-mass=global", "model_mass", "global"), ("num_threads=none", "num_threads", None),
    ("num_threads=2", "num_threads", 2), ("estimate = selected", "estimate", "selected"),
])
def test_settings_take_the_fields_type(text, key, value):
    k, v = tracker_setting(text)
    assert (k, v) == (key, value) and type(v) is type(value)


@pytest.mark.parametrize("text, says", [
    ("sharpness", "KEY=VALUE"), ("nonsense=1", "KEY=VALUE"), ("sharpness=abc", "not a number"),
    ("n_particles=10", "--particles"), ("heading=track", "--heading"),
])
def test_bad_settings_are_one_line(text, says):
    with pytest.raises(argparse.ArgumentTypeError, match=says):
        tracker_setting(text)


def test_values_are_validated_before_the_work():
    assert pipeline.tracker_config(100, "fixed", {"sharpness": 1.0}) == TrackerConfig(
        n_particles=100, sharpness=1.0)
    with pytest.raises(UserError, match="model_mass"):
        pipeline.tracker_config(100, "fixed", {"model_mass": "nope"})
    with pytest.raises(UserError, match="refine"):
        pipeline.tracker_config(100, "fixed", {"refine_steps": -1})


def test_the_parser_collects_repeated_settings(tmp_path):
    args = build_parser().parse_args(["track", str(tmp_path), "--bank", str(tmp_path),
                                      "--tracker", "sharpness=1", "--tracker",
                                      "model_mass=global"])
    assert dict(args.tracker) == {"sharpness": 1.0, "model_mass": "global"}
    assert build_parser().parse_args(["track", str(tmp_path), "--bank",
                                      str(tmp_path)]).tracker is None


def test_changed_settings_are_what_differs_from_the_defaults():
    assert pipeline._changed_settings(TrackerConfig(n_particles=7)) == {}
    assert pipeline._changed_settings(TrackerConfig(sharpness=1.0, heading="track")) == {
        "sharpness": 1.0, "heading": "track"}
