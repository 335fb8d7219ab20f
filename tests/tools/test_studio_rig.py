"""The synthetic studio's rig (tools/studio/rig.py, synth.studio_rig): a ring fitted to the
motion sees the body on every frame, at either placement, with the same cameras for both."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hulltrack.motion.procedural import procedural_motion
from hulltrack.recon.camera import ring_rig
from hulltrack.tools.io.capture import Capture
from hulltrack.tools.studio import place_motion, synthesize_capture
from hulltrack.tools.studio.rig import (
    BODY_PAD,
    STANDARD_RADIUS,
    VIEW_MARGIN,
    body_corners,
    fit_ring_rig,
    view_margin,
)
from hulltrack.tools.studio.synth import PLACEMENTS, studio_rig

SIZE = (320, 240)


@pytest.fixture(scope="module")
def walk():
    """A procedural walk that crosses the room: 3.8 m along +x in 90 frames."""
    return procedural_motion("walk", 90, seed=0)


def _radius(cams, centre_xy):
    return float(np.hypot(*(cams[0].center[:2] - centre_xy)))


def test_view_margin_is_the_share_of_the_image_to_the_nearest_border():
    cam = ring_rig(1, radius=4.0, size=(200, 100))[0]
    # the target projects onto the principal point, (W - 1) / 2 and (H - 1) / 2: half the
    # image from every border
    np.testing.assert_allclose(view_margin([cam], np.array([[0.0, 0.0, 0.9]])), [[0.5]])
    # a point on the ray through pixel (9.5, 49.5) sits 10 px from the left border: 10 / 200
    ray = cam.pixel_rays(np.array([[9.5, 49.5]]))[0]
    p = cam.center + 3.0 * ray
    np.testing.assert_allclose(view_margin([cam], p[None]), [[10 / 200]], atol=1e-9)
    behind = cam.center - 1.0 * (np.array([0.0, 0.0, 0.9]) - cam.center)
    assert view_margin([cam], behind[None])[0, 0] == -1.0


def test_body_corners_hold_every_joint_with_the_pad(walk):
    corners = body_corners(walk)
    pos = walk.positions()
    assert corners.shape == (len(walk), 8, 3)
    lo, hi = corners.min(axis=1), corners.max(axis=1)
    np.testing.assert_allclose(hi - pos.max(axis=1), BODY_PAD)
    np.testing.assert_allclose(lo[:, :2], pos.min(axis=1)[:, :2] - BODY_PAD)
    assert np.all(lo[:, 2] == np.maximum(pos.min(axis=1)[:, 2] - BODY_PAD, 0.0))


def test_the_fitted_ring_sees_the_body_at_both_placements_where_the_standard_one_does_not(walk):
    cams = studio_rig(walk, "fit", 8, SIZE)
    standard = studio_rig(walk, "ring", 8, SIZE)
    for placement in PLACEMENTS:
        placed = place_motion(walk, placement)
        assert view_margin(cams, body_corners(placed)).min() >= VIEW_MARGIN
        assert view_margin(cams, placed.positions()).min() >= VIEW_MARGIN  # every joint
    # the walk leaves the standard ring's views (what the fitted ring is for)
    assert view_margin(standard, place_motion(walk, "world").positions()).min() < 0
    # same lens and images as the standard ring, only further out, around the walk's middle
    for fit, std in zip(cams, standard):
        np.testing.assert_array_equal(fit.K, std.K)
        assert fit.size == std.size == SIZE and fit.name == std.name
        assert fit.center[2] == pytest.approx(std.center[2])
    both = np.concatenate([body_corners(place_motion(walk, p)) for p in PLACEMENTS])
    mid = (both[..., :2].reshape(-1, 2).min(0) + both[..., :2].reshape(-1, 2).max(0)) / 2
    assert np.allclose([_radius([c], mid) for c in cams], _radius(cams, mid))
    assert _radius(cams, mid) > STANDARD_RADIUS


def test_a_motion_the_standard_ring_sees_keeps_its_radius(walk):
    # the treadmill walk alone: the standard ring sees it, so the fit is the standard ring
    # moved to the middle of the body's box (a few cm from the origin)
    corners = body_corners(place_motion(walk, "treadmill"))
    assert view_margin(ring_rig(8, size=SIZE), corners).min() >= VIEW_MARGIN
    cams = fit_ring_rig(corners, 8, SIZE)
    xy = corners[..., :2].reshape(-1, 2)
    mid = (xy.min(0) + xy.max(0)) / 2
    expect = ring_rig(8, size=SIZE, target=(mid[0], mid[1], 0.9))
    for c, e in zip(cams, expect):
        np.testing.assert_allclose(c.center, e.center, atol=1e-9)
        np.testing.assert_allclose(c.R, e.R, atol=1e-12)
    assert np.linalg.norm(mid) < 0.2


@settings(max_examples=25, deadline=None)
@given(cx=st.floats(-5, 5), cy=st.floats(-5, 5), sx=st.floats(0.1, 4), sy=st.floats(0.1, 4),
       top=st.floats(0.5, 2.2), n=st.integers(3, 10), seed=st.integers(0, 2**16))
def test_the_fit_is_the_smallest_grid_radius_that_sees_the_points(cx, cy, sx, sy, top, n,
                                                                   seed):
    rng = np.random.default_rng(seed)
    pts = np.column_stack([cx + sx * rng.uniform(-1, 1, 50), cy + sy * rng.uniform(-1, 1, 50),
                           top * rng.uniform(0, 1, 50)])
    cams = fit_ring_rig(pts, n, SIZE)
    assert len(cams) == n and view_margin(cams, pts).min() >= VIEW_MARGIN
    mid = (pts[:, :2].min(0) + pts[:, :2].max(0)) / 2
    radius = _radius(cams, mid)
    assert radius >= STANDARD_RADIUS - 1e-9
    if radius > STANDARD_RADIUS + 1e-6:  # 5 cm closer does not see every point
        closer = ring_rig(n, radius=radius - 0.05, size=SIZE, target=(mid[0], mid[1], 0.9))
        assert view_margin(closer, pts).min() < VIEW_MARGIN


def test_a_motion_no_ring_can_see_is_refused():
    with pytest.raises(ValueError, match="no ring"):
        fit_ring_rig(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), 4, SIZE, margin=0.6)
    with pytest.raises(ValueError, match="finite"):
        fit_ring_rig(np.zeros((0, 3)), 4, SIZE)


def test_both_placements_of_a_clip_get_the_same_cameras(tmp_path, walk, caplog):
    clip = walk.slice(0, 60)
    caps = {}
    with caplog.at_level(logging.WARNING, logger="hulltrack.tools.studio.synth"):
        for placement in PLACEMENTS:
            caps[placement] = Capture.open(synthesize_capture(
                clip, tmp_path / placement, size=(64, 48), frames=(57, 60),
                placement=placement, rig="fit", n_cameras=4, progress=False))
    assert "leaves the image" not in caplog.text
    tread, world = caps["treadmill"].cameras, caps["world"].cameras
    expect = studio_rig(clip.slice(57, 60), "fit", 4, (64, 48))
    for a, b, e in zip(tread, world, expect):
        for key in ("K", "R", "t"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
            np.testing.assert_allclose(getattr(a, key), getattr(e, key), atol=1e-9)
    meta = json.loads((tmp_path / "world" / "capture.json").read_text())
    assert meta["synthetic"]["rig"] == "fit"
    assert view_margin(world, caps["world"].motion().positions()).min() >= VIEW_MARGIN


def test_the_standard_ring_warns_when_the_body_leaves_a_view(tmp_path, walk, caplog):
    with caplog.at_level(logging.WARNING, logger="hulltrack.tools.studio.synth"):
        synthesize_capture(walk, tmp_path / "w", size=(64, 48), frames=(85, 88),
                           placement="world", n_cameras=4, progress=False)
    assert "leaves the image of camera(s)" in caplog.text and "--rig fit" in caplog.text
    meta = json.loads((tmp_path / "w" / "capture.json").read_text())
    assert meta["synthetic"]["rig"] == "ring"


def test_a_rig_and_cameras_together_or_an_unknown_rig_are_refused(tmp_path, walk):
    with pytest.raises(ValueError, match="not both"):
        synthesize_capture(walk, tmp_path / "a", cameras=ring_rig(2, size=(64, 48)),
                           rig="fit", progress=False)
    with pytest.raises(ValueError, match="rig must be"):
        synthesize_capture(walk, tmp_path / "b", rig="dome", progress=False)
    with pytest.raises(ValueError, match="rig must be"):
        studio_rig(walk, "dome")
    assert not any(tmp_path.iterdir())
